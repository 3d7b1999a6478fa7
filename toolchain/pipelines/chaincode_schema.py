"""Every key of a chain-code recipe (task: chaincode): type, default and meaning.

Defaults are seed 000's configuration; `recipes/chaincode-mlp.yaml` lists every key with
the same meaning as a comment.
"""

from toolchain.data.wooden_pieces import PAINTS, SHAPES, STYLES
from toolchain.features.slope_codes import ENCODINGS
from toolchain.models.mlp import ACTIVATIONS
from toolchain.recipe import Key, Section
from toolchain.train.classifier import LOSSES, OPTIMIZERS

SCHEMA = Section(
    "chain-code shape classifier (seed 000)",
    task=Key(str, "chaincode", "which pipeline the recipe drives", choices=("chaincode",)),
    seed=Key(int, 0, "seed of the scene generator, the split and the weight initialisation", low=0),
    device=Key(str, "cpu", "torch device for training: cpu, cuda or cuda:N"),
    workers=Key(int, 0, "processes for rendering and pre-processing; 0 = one per CPU core", low=0),
    data=Section(
        "where the images come from",
        path=Key(str, None, "folder with one sub-folder of images per class; null = render the scenes below",
                 nullable=True),
        classes=Key(list, list(SHAPES), "class names in output order; also the class folder names", of=str,
                    length=(2, 256)),
        split=Key(list, [0.6, 0.2, 0.2], "train / validation / test fractions, per class", of=float, length=3,
                  low=0.0),
        scenes=Section(
            "the synthetic scene generator (used when data.path is null)",
            per_class=Key(int, 600, "scenes rendered per class", low=1),
            width=Key(int, 320, "image width, pixels", low=64),
            height=Key(int, 240, "image height, pixels", low=64),
            target=Key(str, "red", "paint of the one target piece per scene", choices=tuple(PAINTS)),
            distractors=Key(list, [1, 4], "fewest and most distractor pieces of other colours", of=int, length=2,
                            low=0),
            style=Key(str, "lab", "look of the scenes: lab (training) or shifted (other tables, light, camera)",
                      choices=tuple(STYLES)),
        ),
    ),
    features=Section(
        "pre-processing: colour filter, object region, crack code, slope codes",
        colour=Section(
            "the colour filter that selects the target piece's top face",
            space=Key(str, "hsv", "colour space of the bounds", choices=("hsv", "rgb")),
            lower=Key(list, [170, 70, 30], "lower bounds (HSV: H 0-179, S, V 0-255; RGB: 0-255); "
                      "a lower hue above the upper one wraps through 0", of=int, length=3, low=0, high=255),
            upper=Key(list, [8, 255, 255], "upper bounds, same units", of=int, length=3, low=0, high=255),
            relative_value=Key(float, 0.75, "keep pixels at least this fraction as bright as the brightest match "
                               "nearby (drops darker side faces); 0 = off", low=0.0, high=1.0),
            relative_radius=Key(int, 12, "radius of 'nearby' for relative_value, pixels", low=1),
        ),
        clean_up=Key(int, 3, "kernel size of a morphological open then close; 0 = none", low=0),
        min_area=Key(int, 150, "smallest object region, pixels; smaller is a miss", low=1),
        parts=Key(int, 16, "sub-sequences the crack code is cut into = network inputs", low=1),
        levels=Key(int, 32, "slope quantisation levels (32 = 5-bit codes)", low=2),
        encoding=Key(str, "absolute", "absolute slopes, or difference (turn angles, rotation-invariant)",
                     choices=ENCODINGS),
    ),
    model=Section(
        "the multilayer perceptron (inputs = features.parts, outputs = number of classes)",
        hidden=Key(int, 32, "hidden neurons", low=1),
        activation=Key(str, "tansig", "hidden activation: tansig (tanh) or logsig", choices=tuple(ACTIVATIONS)),
        init=Key(str, "nguyen_widrow", "hidden-layer initialisation: nguyen_widrow (MATLAB's) or uniform",
                 choices=("nguyen_widrow", "uniform")),
    ),
    train=Section(
        "back-propagation training with early stopping on the validation split",
        optimizer=Key(str, "gd", "gd (gradient descent with momentum) or adam", choices=OPTIMIZERS),
        lr=Key(float, 0.1, "learning rate", low=0.0),
        momentum=Key(float, 0.95, "momentum of gd (ignored by adam)", low=0.0, high=1.0),
        weight_decay=Key(float, 0.0, "L2 weight decay", low=0.0),
        loss=Key(str, "mse", "mse on one-hot targets (the paper's) or cross_entropy", choices=LOSSES),
        epochs=Key(int, 6000, "most epochs (full passes over the training split)", low=1),
        batch_size=Key(int, 0, "samples per step; 0 = the whole training split (batch training)", low=0),
        patience=Key(int, 500, "stop after this many epochs without a better validation loss", low=1),
        checkpoint_every=Key(int, 200, "epochs between checkpoints (a stopped run resumes from the last)", low=1),
    ),
)
