# YOLOv3-tiny on your own labelled images: copy this file, point data.path at your folder, run.
#
# The CPU recipe's network (Darknet's cfg at half width, 256 x 256) with what a dataset of one's
# own needs: anchors fitted to your boxes (k-means), a budget of images seen instead
# of a fixed epoch count (warm-up and decay scale to your dataset's size), validation every 2
# epochs and a stop on a plateau. Mosaic and multi-scale (here) and the photometric keys (the
# stock recipe's) are off: at this budget they cost test mAP on the rendered scenes (README).
# Without data.path it trains on the rendered scenes.
#
# Run it on a YOLO folder (data.yaml, images/, labels/; datasets/README.md):
#   toolchain run recipes/yolov3-tiny-user.yaml data.path=path/to/my-bins --out runs/my-bins
# Labelme or COCO labels: convert first, then train on the converted folder:
#   toolchain data recipes/yolov3-tiny-user.yaml --convert path/to/labelme --out runs/converted
#   toolchain run recipes/yolov3-tiny-user.yaml data.path=runs/converted/data/dataset --out runs/my-bins
# Override example (a GPU, Darknet's full width at 416, a larger budget):
#   toolchain run recipes/yolov3-tiny-user.yaml data.path=my-bins model.width=1 model.size=416 train.images=400000 --device cuda
# On 2 CPU cores the shipped budget (48,000 images) takes about 25-30 minutes (README: "Your own images").

base: yolov3-tiny-cpu.yaml   # every key not set here comes from the CPU recipe (and the stock one under it)

model:
  anchors: kmeans          # anchors fitted by k-means to your training boxes at model.size

data:
  path: null               # your YOLO dataset folder; null = render the CPU recipe's bin scenes

train:
  images: 48000            # budget in images seen: 30 epochs of 1,600 images, 97 of 500 (whole batches; the schedule scales)
  eval_every: 2            # epochs between validation mAP checks (the best check's weights are kept)
  patience: 5              # stop after 5 checks (10 epochs) without an mAP@0.5 gain of more than min_delta
  min_delta: 0.001         # mAP@0.5 a check must gain to count as better
  mosaic: 0.0              # chance of a four-image mosaic; measured on the rendered scenes it cost test mAP at this budget (README)
  multiscale: 0.0          # each batch at a multiple of 32 within size x (1 +- multiscale); off, as mosaic
