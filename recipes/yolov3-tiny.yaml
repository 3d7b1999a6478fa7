# Darknet's YOLOv3-tiny for bin picking (seed 001, Zhang et al. 2023), stock, for GPU users.
#
# The network is Darknet's own cfg (cfg/yolov3-tiny.cfg, 416 x 416, two heads at 13 x 13 and
# 26 x 26, Darknet's COCO anchors) with its class count set from the dataset; it trains on
# rendered bin-picking scenes (forged blanks, rings, flanges, brackets and the hand of a
# worker, for the safety stop) and is evaluated as Darknet's `detector map` does. The trained
# model is also written as Darknet cfg + .weights and ONNX (<out>/train/).
#
# Run it on a GPU:
#   toolchain run recipes/yolov3-tiny.yaml --device cuda
# On several GPUs (DDP; train.batch_size is the global batch):
#   torchrun --nproc_per_node=4 -m toolchain train recipes/yolov3-tiny.yaml --device cuda
# Override example (your own YOLO-format data, 200 epochs):
#   toolchain run recipes/yolov3-tiny.yaml data.path=datasets/my-bins train.epochs=200 --device cuda
# On a 2-core CPU machine use recipes/yolov3-tiny-cpu.yaml instead.

task: detector             # pipeline: detector (Darknet cfg model, YOLO loss, mAP)
seed: 0                    # seed of the scene generator, anchors, weights and augmentation
device: cpu                # torch device for training: cpu, cuda or cuda:N (--device does the same)
workers: 0                 # processes for rendering and checking images; 0 = one per CPU core

model:
  cfg: cfg/yolov3-tiny.cfg # Darknet cfg file, relative to this recipe's folder (Darknet's own file)
  size: 416                # network input width = height, pixels (a multiple of 32)
  width: 1.0               # width multiplier of the conv filters (the heads keep theirs)
  anchors: cfg             # cfg (the cfg's anchors) or kmeans (fitted to the training boxes at this size)
  weights: null            # Darknet .weights to start from, relative to this recipe's folder; null = random

data:
  path: null               # YOLO dataset folder (data.yaml, images/, labels/); null = render the scenes below
  scenes:                  # the synthetic bin-picking generator, used when data.path is null
    count: 4000            # scenes rendered
    width: 416             # image width, pixels
    height: 416            # image height, pixels
    style: lab             # lab (the training look) or shifted (other bins, light, camera height)
    split: [0.8, 0.05, 0.15]   # train / val / test fractions (also for data --convert)

train:                     # Darknet's recipe: SGD with momentum and decay, burn-in warm-up
  epochs: 100              # passes over the training images
  batch_size: 64           # images per optimizer step, over all processes
  optimizer: sgd           # sgd (Darknet: momentum), adam or adamw
  lr: 0.02                 # peak learning rate after warm-up (the loss is per image, as Darknet's)
  momentum: 0.9            # SGD momentum (Adam's beta1)
  weight_decay: 0.0005     # weight decay of conv weights (not batch-norm scales or biases)
  warmup_epochs: 2.0       # warm-up (Darknet's burn_in) length in epochs; 0 = none
  warmup: linear           # warm-up shape: linear or darknet ((step/burn_in)^4)
  schedule: cosine         # learning-rate schedule: cosine, steps or constant
  final_lr: 0.02           # cosine: last learning rate as a fraction of lr
  steps: [0.8, 0.9]        # steps: fractions of the run at which lr is multiplied by step_scale
  step_scale: 0.1          # steps: factor applied to lr at each of them (Darknet's scales)
  ema: 0.0                 # decay of an exponential moving average of the weights; 0 = off
  box_loss: mse            # box term: mse (Darknet's) or giou (AlexeyAB iou_loss=giou)
  sparsity: 0.0            # L1 penalty on the BN scales (network slimming), so that prune.rule finds channels to remove
  grad_clip: 10.0          # clip the gradient norm to this; 0 = off (Darknet does not clip)
  flip: 0.5                # chance of a horizontal flip
  hue: 0.1                 # Darknet hue jitter (fraction of the hue circle)
  saturation: 1.5          # Darknet saturation jitter (factor)
  exposure: 1.5            # Darknet exposure jitter (factor)
  scale: 0.25              # random zoom in 1 +- scale
  translate: 0.1           # random shift, fraction of the network size
  eval_every: 10           # epochs between validation mAP checks (the best epoch is kept); 0 = keep the last
  checkpoint_every: 5      # epochs between checkpoints (a stopped run resumes from the last)
  amp: auto                # mixed precision: auto (bf16 on CUDA), off, or bf16 (also on CPU)
  threads: 0               # torch threads per process; 0 = the cores it may use

prune:                     # TYDET compression (toolchain prune): off while drop_heads is [], auto_drop_below null, rule none
  drop_heads: []           # [yolo] heads to drop by position (0 = 13 x 13, 1 = 26 x 26), with the branch feeding only them
  auto_drop_below: null    # instead: drop every head whose removal costs less than this val mAP@0.5
  rule: none               # channels: ab (the paper's |a| and |b| thresholds), gamma or a (a global percentile), none
  area: kernel             # ab: the W x H of the threshold 1/(C x W x H) is the kernel's or the feature map's
  b_limit: 0.0001          # ab: the largest |b| of a channel that goes
  percentile: 50.0         # gamma, a: the percentile of all prunable channels that goes
  scope: global            # gamma, a: global (one threshold over all prunable channels) or layer (each layer loses that share)
  min_channels: 8          # fewest channels a conv keeps
  multiple: 8              # kept channels rounded up to a multiple of this (FPGA tiles)
  epochs: 10               # fine-tuning epochs after pruning (resumable); 0 = none
  lr_scale: 0.1            # fine-tuning learning rate, fraction of train.lr

gate:                      # prune exits 1 when the fine-tuned model fails either bound
  min_map50: 0.0           # lowest accepted test mAP@0.5
  max_drop: 1.0            # largest accepted drop of test mAP@0.5 from the trained model

limits:                    # sizes checked before anything is allocated (a bad or hostile file fails with one line)
  image_pixels: 50000000   # largest image accepted, width x height from its header; larger ones are reported and skipped
  model_parameters: 200000000      # most parameters of the network the cfg describes, counted before any layer is built
  feature_map_elements: 500000000  # most feature-map values of one image through the network, counted likewise

eval:                      # evaluation as Darknet's `detector map` does it
  conf: 0.005              # score floor of the detections evaluated
  nms_iou: 0.45            # IoU of the class-wise non-maximum suppression
  threshold: 0.25          # confidence at which precision, recall and F1 are reported
  draw: 8                  # test images drawn with their predicted boxes (eval/examples.jpg)
