"""The `qat:` recipe section of the families with trained weights (the MLP and the detector).

Quantization-aware fine-tuning (`train/qat.py`) runs after quantize, on its graph; with
`epochs: 0` (the default) there is none and export writes the quantize stage's graph. The
fruit sorter has no `qat:` section: its classifier has no trained weights to move (its
intervals are fitted as integers from the start).
"""

from toolchain.recipe import Key, Section


def qat_section(lr: float, batch_size: int, epochs_doc: str) -> Section:
    return Section(
        "quantization-aware fine-tuning of the quantized graph in its own arithmetic (after quantize, before export)",
        epochs=Key(int, 0, f"passes over the training split; 0 = none (export writes quantize's graph). {epochs_doc}",
                   low=0),
        lr=Key(float, lr, "Adam's learning rate on the weights' and biases' real values", low=0.0),
        batch_size=Key(int, batch_size, "samples per step", low=1),
        checkpoint_every=Key(int, 1, "epochs between checkpoints (a stopped run resumes from the last)", low=1),
    )
