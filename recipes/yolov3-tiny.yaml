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
  anchors: auto            # auto (kmeans with data.path, else the cfg's), cfg (the cfg's anchors) or kmeans (fitted to the training boxes at this size)
  weights: null            # Darknet .weights to start from, relative to this recipe's folder; null = random

data:
  path: null               # YOLO dataset folder (data.yaml, images/, labels/); null = render the scenes below
  scenes:                  # the synthetic bin-picking generator, used when data.path is null
    count: 4000            # scenes rendered
    width: 416             # image width, pixels
    height: 416            # image height, pixels
    style: lab             # lab (the training look), shifted (other bins, light, camera height) or tote (held out: totes, pallets, other parts)
    split: [0.8, 0.05, 0.15]   # train / val / test fractions (also for data --convert)

train:                     # Darknet's recipe: SGD with momentum and decay, burn-in warm-up
  epochs: 100              # passes over the training images
  images: 0                # budget in images seen instead of epochs (the schedule scales to it); 0 = epochs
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
  aspect: 0.2              # random aspect change: width / height scaled by U(1 - aspect, 1 + aspect)
  mosaic: 0.0              # chance of a four-image mosaic (each image at its own scale); 0 = off
  multiscale: 0.0          # each batch at a multiple of 32 within size x (1 +- multiscale); 0 = off
  brightness: 0.0          # brightness shift up to this fraction of full scale; 0 = off
  contrast: 0.0            # contrast scaled by U(1 - c, 1 + c); 0 = off
  gamma: 0.0               # gamma up to 1 + gamma or its inverse; 0 = off
  temperature: 0.0         # colour temperature: R x (1 + t), B x (1 - t), |t| up to this; 0 = off
  blur: 0.0                # Gaussian blur, sigma up to this many pixels; 0 = off
  noise: 0.0               # sensor noise, sigma up to this many grey levels; 0 = off
  occlusion: 0.0           # chance of one occluding rectangle; 0 = off
  eval_every: 10           # epochs between validation mAP checks (the best epoch is kept); 0 = keep the last
  patience: 0              # stop after this many checks without an mAP@0.5 gain above min_delta; 0 = whole budget
  min_delta: 0.0           # mAP@0.5 gain a check must make to count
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
  distill: 0.0             # weight of distillation from the unpruned model while fine-tuning; 0 = the labels alone

quantize:                  # dynamic fixed point of the deployed model (toolchain quantize; seed 001), BN folded
  norm: l2                 # error norm the per-tensor exponent search minimises: l1, l2 or linf
  calibration_images: 16   # training images (spread over the split) the feature maps' exponents are chosen on
  leaky_bits: 8            # width of leaky's multiplier m, slope m / 2^s nearest 0.1: 8 = 205/2048, 2 = shift-add 3/32, 1 = x >> 3
  default:                 # formats of every layer, unless its kind (kinds) or its own entry (layers) says otherwise
    weight_bits: 8         # folded conv weights
    bias_bits: 16          # folded biases, pre-loaded into the accumulators
    accumulator_bits: 32   # conv accumulators (saturate or wrap once, when written out)
    activation_bits: 8     # each layer's output feature map (a head's: its raw words)
    rounding: half_up      # floor, half_up (add half, then shift), half_even or toward_zero
    overflow: saturate     # saturate or wrap
    conv: direct           # the convolution's hardware form: direct, or winograd (F(2x2, 3x3); 3x3 stride-1 layers)
    pool: separate         # a conv then a 2x2 stride-2 max-pool: separate ops, or fused (the max of each output tile)
  kinds:                   # overrides per kind of layer (same keys as default); null keeps the default
    conv:                  # every [convolutional] layer
      weight_bits: null    # folded conv weights
      bias_bits: null      # folded biases
      accumulator_bits: null # conv accumulators
      activation_bits: null # output feature map
      rounding: null       # rounding
      overflow: null       # overflow
      conv: null           # direct or winograd
      pool: null           # separate or fused
    head:                  # the convolutions feeding a [yolo] layer, after conv
      weight_bits: null    # folded conv weights
      bias_bits: null      # folded biases
      accumulator_bits: null # conv accumulators
      activation_bits: 16  # its raw words, to the processor: fine enough to rank the scores
      rounding: null       # rounding
      overflow: null       # overflow
      conv: null           # direct or winograd
      pool: null           # separate or fused
    route:                 # the concatenation of a [route] of several layers
      weight_bits: null    # folded conv weights
      bias_bits: null      # folded biases
      accumulator_bits: null # conv accumulators
      activation_bits: null # output feature map
      rounding: null       # rounding
      overflow: null       # overflow
      conv: null           # direct or winograd
      pool: null           # separate or fused
  layers: {}               # overrides of one layer by name, e.g. layer13: {weight_bits: 6} (Darknet's layer index i)
  search:                  # per-layer word lengths narrowed under a budget (writes quantize/search.yaml)
    budget: null           # largest accepted drop of deployed val mAP@0.5 from float; null = no search
    widths: [7, 6, 5, 4]   # word lengths tried below each layer's own, widest first
    images: 100            # val images each trial is scored on

qat:                       # fine-tuning of the quantized graph in its own arithmetic (toolchain qat), after quantize
  epochs: 0                # passes over the training split; 0 = none (export writes quantize's graph)
  lr: 0.0001               # Adam's learning rate on the weights' and biases' real values
  batch_size: 8            # images per step
  checkpoint_every: 1      # epochs between checkpoints (a stopped run resumes from the last)

export:                    # files for the accelerator (toolchain export)
  tiles: [8, 8]            # [Tcout, Tcin] of WeightBuffer[Tcout][Tcin][K][K]: weights stored tile by tile, zero-padded
  formats: [bin, mem, coe, mif, c]   # bin: weights.bin + index (every layer); mem/coe/mif: the small layers; c: header
  rom_max_bits: 589824     # a parameter of at most this many bits also gets mem/coe/mif images (16 x 36 Kb block RAMs)
  test_vectors: 2          # test images written as input words with their expected head words
  clock_mhz: 150.0         # the accelerator's clock, for the cost table's frames per second (seed 001: 150 MHz)
  bytes_per_cycle: 8.0     # memory bytes moved per clock (one 64-bit AXI port), for the cost table
  hls:                     # the accelerator as HLS C++ (seed 001's Algorithm 1) with its C simulation test bench
    enabled: true          # write hls_accelerator.cpp/.h, hls_layers.h, hls_testbench.cpp, Makefile, CMakeLists.txt
    pixel_tiles: [26, 26]  # [rows, columns] of a conv's output map per pixel tile (even)
    vectors: 64            # synthesised layer-vector cases per layer at most (hls_layer_vectors.mem)

verify:                    # the bit-true check of the exported files (toolchain verify)
  source: bin              # the files the engine rebuilds the graph from: bin or c
  sqnr_images: 16          # test images the per-layer SQNR table and the profiling plot are measured on

gate:                      # prune exits 1 when the fine-tuned model fails min_map50 / max_drop; verify when the deployed one fails the rest
  min_map50: 0.0           # prune: lowest accepted test mAP@0.5
  max_drop: 1.0            # prune: largest accepted drop of test mAP@0.5 from the trained model
  metric: map50            # verify: the gated figure, map50 (mAP@0.5) or map50_95 (COCO mAP@[.5:.95])
  min_deployed: 0.0        # verify: lowest accepted deployed (bit-true) value of the metric
  max_deployed_drop: 0.005 # verify: largest accepted drop of the metric from the float model

limits:                    # sizes checked before anything is allocated (a bad or hostile file fails with one line)
  image_pixels: 50000000   # largest image accepted, width x height from its header; larger ones are reported and skipped
  model_parameters: 200000000      # most parameters of the network the cfg describes, counted before any layer is built
  feature_map_elements: 500000000  # most feature-map values of one image through the network, counted likewise

eval:                      # evaluation as Darknet's `detector map` does it
  conf: 0.005              # score floor of the detections evaluated
  nms_iou: 0.45            # IoU of the class-wise non-maximum suppression
  threshold: 0.25          # confidence at which precision, recall and F1 are reported
  draw: 8                  # test images drawn with their predicted boxes (eval/examples.jpg)
