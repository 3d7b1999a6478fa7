"""The Ultralytics half of `detector_vs_ultralytics.py`; runs inside the Ultralytics venv.

Not meant to be run by hand: `detector_vs_ultralytics.py` starts it with the Ultralytics
venv's python, `YOLO_OFFLINE=1` and a private `YOLO_CONFIG_DIR`, and reads the JSON it
writes. Three jobs, each trains or predicts the way a user of Ultralytics would (the
library is not patched; timings come from its public callbacks):

    python ultralytics_side.py speed   --data D.yaml --out speed.json  [--images 192]
    python ultralytics_side.py train   --data D.yaml --out train.json  --hours H --project DIR
    python ultralytics_side.py predict --data D.yaml --out boxes.json  --weights best.pt --images-dir DIR

`speed` trains `yolov3-tiny.yaml` from scratch for 2 epochs on the first --images training
images without per-epoch validation and reports images/s of each epoch's training loop
(data loading, forward, loss, backward, optimizer), the second epoch being the figure.
`train` trains for `time=H` hours (Ultralytics re-plans its epochs and LR schedule after
each epoch to fit) with default hyperparameters and reports per-epoch timings and its own
val mAP. `predict` writes per-image boxes in original pixels for our evaluator, gathered
the way Ultralytics' own validator gathers them (multi-label, class-wise NMS) but at
--conf and --iou, and also reports Ultralytics' own mAP on the test split at its defaults.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from ultralytics import YOLO
from ultralytics.data.augment import LetterBox
from ultralytics.utils import nms, ops

MODEL_YAML = "yolov3-tiny.yaml"   # Ultralytics' anchor-free v3-tiny, ~12.1M parameters with 5 classes


class EpochClock:
    """Per-epoch wall times from Ultralytics' callbacks: the training loop alone, and the whole
    epoch (loop + validation + saving), plus the thread and worker counts it trained with."""

    def __init__(self, model: YOLO):
        self.epochs: list[dict] = []
        self.threads = self.workers = None
        self.train_start = self.last_epoch_end = None
        for event in ("on_train_start", "on_train_epoch_start", "on_train_batch_end", "on_train_epoch_end",
                      "on_fit_epoch_end"):
            model.add_callback(event, getattr(self, event))

    def on_train_start(self, trainer) -> None:
        self.threads, self.workers = torch.get_num_threads(), trainer.train_loader.num_workers
        self.train_start = time.perf_counter()

    def on_train_epoch_start(self, trainer) -> None:
        self.epoch_start, self.batches = time.perf_counter(), 0

    def on_train_batch_end(self, trainer) -> None:
        self.batches += 1

    def on_train_epoch_end(self, trainer) -> None:
        # A time-limited run may stop mid-epoch, so count images from the batches actually run.
        images = min(self.batches * trainer.batch_size, len(trainer.train_loader.dataset))
        seconds = time.perf_counter() - self.epoch_start
        self.epochs.append({"epoch": trainer.epoch + 1, "images": images, "loop_s": round(seconds, 2),
                            "images_per_second": round(images / seconds, 2)})

    def on_fit_epoch_end(self, trainer) -> None:
        self.last_epoch_end = time.perf_counter()
        self.epochs[-1]["epoch_s"] = round(self.last_epoch_end - self.epoch_start, 2)
        self.epochs[-1]["val_map50"] = round(float(trainer.metrics.get("metrics/mAP50(B)", float("nan"))), 4)

    def summary(self) -> dict:
        loop_s = sum(e["loop_s"] for e in self.epochs)
        return {"threads": self.threads, "workers": self.workers, "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
                "epochs": self.epochs, "train_wall_s": round(self.last_epoch_end - self.train_start, 1),
                "loop_s": round(loop_s, 1),
                "images_per_second": round(sum(e["images"] for e in self.epochs) / loop_s, 2)}


def fresh_model() -> YOLO:
    return YOLO(MODEL_YAML)    # built from the YAML: random weights, nothing downloaded


def parameter_count(model: YOLO) -> int:
    return sum(p.numel() for p in model.model.parameters())


def common_train_args(args) -> dict:
    # As a user trains on this CPU: no pretrained weights, no AMP (its check would download
    # yolo26n.pt; AMP is for CUDA anyway); everything else at Ultralytics' defaults.
    return dict(data=str(args.data), imgsz=args.imgsz, batch=args.batch, workers=args.workers, device="cpu",
                pretrained=False, amp=False, exist_ok=True, verbose=False)


def speed(args) -> dict:
    """Images/s of the training loop, second epoch (the first builds oneDNN's kernels and plots)."""
    model = fresh_model()
    clock = EpochClock(model)
    # close_mosaic=0: in a 2-epoch run the default (10) would switch mosaic off from the
    # start, while a real run trains with mosaic on in all but its last 10 epochs.
    model.train(**common_train_args(args), epochs=2, fraction=args.images, val=False, close_mosaic=0, plots=False,
                project=str(args.project), name="speed")
    figures = clock.summary()
    figures["images_per_second"] = figures["epochs"][-1]["images_per_second"]
    return {"params": parameter_count(model), **figures}


def train(args) -> dict:
    model = fresh_model()
    clock = EpochClock(model)
    started = time.perf_counter()
    model.train(**common_train_args(args), time=args.hours, project=str(args.project), name="train")
    trainer = model.trainer
    # Counted after training: the YAML's 80-class head is only cut to the data's 5 classes then.
    return {"params": parameter_count(model), **clock.summary(), "process_wall_s": round(time.perf_counter() - started, 1),
            "best": str(trainer.best), "time_hours": args.hours,
            "final_val_map50": round(float(trainer.metrics.get("metrics/mAP50(B)", float("nan"))), 4),
            "final_val_map50_95": round(float(trainer.metrics.get("metrics/mAP50-95(B)", float("nan"))), 4)}


@torch.inference_mode()
def boxes_in_pixels(net: torch.nn.Module, paths: list[Path], imgsz: int, conf: float, iou: float,
                    batch: int = 16) -> dict:
    """Per image [[x1, y1, x2, y2, score, class], ...] in original pixels, every class above
    `conf` (multi-label, as Ultralytics' validator and Darknet do), class-wise NMS at `iou`."""
    letterbox = LetterBox((imgsz, imgsz), auto=False, stride=32)
    found = {}
    for start in range(0, len(paths), batch):
        chunk = paths[start:start + batch]
        originals = [cv2.imread(str(p)) for p in chunk]
        boxed = np.stack([letterbox(image=im)[..., ::-1].transpose(2, 0, 1) for im in originals])   # BGR -> RGB
        preds = net(torch.from_numpy(np.ascontiguousarray(boxed)).float() / 255)
        # max_det high enough never to cut (320 cells x 5 classes at 256 px): our side keeps all.
        kept = nms.non_max_suppression(preds, conf, iou, multi_label=True, max_det=10_000)
        for path, image, rows in zip(chunk, originals, kept):
            rows = rows[:, :6].clone()
            rows[:, :4] = ops.scale_boxes((imgsz, imgsz), rows[:, :4], image.shape[:2])
            found[str(path.resolve())] = rows.double().tolist()
    return found


def predict(args) -> dict:
    model = YOLO(str(args.weights))
    net = model.model.float().eval()
    paths = sorted(p for p in Path(args.images_dir).iterdir() if p.suffix.lower() in {".jpg", ".png"})
    started = time.perf_counter()
    found = boxes_in_pixels(net, paths, args.imgsz, args.conf, args.iou)
    seconds = time.perf_counter() - started
    # For reference: Ultralytics' own figures on the same split, at its val defaults (conf 0.001, IoU 0.7).
    own = model.val(data=str(args.data), split="test", imgsz=args.imgsz, batch=args.batch, device="cpu",
                    workers=args.workers, plots=False, verbose=False, project=str(args.project), name="test",
                    exist_ok=True)
    return {"conf": args.conf, "iou": args.iou, "predict_images_per_second": round(len(paths) / seconds, 1),
            "own_test_map50": round(float(own.box.map50), 4), "own_test_map50_95": round(float(own.box.map), 4),
            "boxes": found}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("job", choices=("speed", "train", "predict"))
    parser.add_argument("--data", type=Path, required=True, help="Ultralytics data YAML")
    parser.add_argument("--out", type=Path, required=True, help="JSON file to write")
    parser.add_argument("--project", type=Path, default=Path("/tmp/ultralytics-side"))
    parser.add_argument("--imgsz", type=int, default=256)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--images", type=int, default=192, help="speed: training images per epoch")
    parser.add_argument("--hours", type=float, default=None, help="train: Ultralytics' time= budget")
    parser.add_argument("--weights", type=Path, default=None, help="predict: best.pt")
    parser.add_argument("--images-dir", type=Path, default=None, help="predict: folder of test images")
    parser.add_argument("--conf", type=float, default=0.005)
    parser.add_argument("--iou", type=float, default=0.45)
    args = parser.parse_args()
    figures = {"speed": speed, "train": train, "predict": predict}[args.job](args)
    args.out.write_text(json.dumps(figures))


if __name__ == "__main__":
    main()
