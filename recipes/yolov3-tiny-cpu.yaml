# YOLOv3-tiny for bin picking (seed 001), sized to train on a 2-core CPU in about 15 minutes.
#
# Darknet's cfg at half width (conv filters x 0.5, the heads keep theirs) and 256 x 256
# input, anchors fitted by k-means to the training boxes, 2,000 rendered scenes. On this
# project's 2-core machine it reaches mAP@0.5 0.987 on its test split (see README Figures).
#
# Run it:
#   toolchain run recipes/yolov3-tiny-cpu.yaml
# Override example (train longer, mixed precision on a CPU with AMX):
#   toolchain run recipes/yolov3-tiny-cpu.yaml train.epochs=40 train.amp=bf16

base: yolov3-tiny.yaml     # every key not set here comes from the stock recipe

model:
  size: 256                # network input width = height, pixels
  width: 0.5               # width multiplier of the conv filters: 2.18 M parameters, 0.53 BFLOPs at 256
  anchors: kmeans          # anchors fitted to the training boxes at 256 px

data:
  scenes:
    count: 2000            # scenes rendered
    split: [0.8, 0.05, 0.15]   # 1,600 train, 100 val, 300 test
    width: 256             # image width, pixels
    height: 256            # image height, pixels

train:
  epochs: 24               # passes over the training images
  batch_size: 16           # images per optimizer step
  eval_every: 6            # epochs between validation mAP checks
