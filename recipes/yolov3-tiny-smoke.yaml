# A few seconds of the whole detector flow (seed 001), for the test suite.
#
# Everything is recipes/yolov3-tiny-cpu.yaml but a tiny network (width 0.125, 96 x 96) on
# 40 small rendered scenes for 2 epochs: it checks that data, train, eval, quantize, export
# and verify run and write their files, not that the detector is good
# (benchmarks/detector_train_cpu.py and benchmarks/detector_fixed_point.py do that). A
# network trained for seconds finds next to nothing, so its deployed mAP is noise: the
# verify gate here only asks that the files are made and scored.
#
# Run it:
#   toolchain run recipes/yolov3-tiny-smoke.yaml
# Override example:
#   toolchain run recipes/yolov3-tiny-smoke.yaml train.epochs=5

base: yolov3-tiny-cpu.yaml # every key not set here comes from the CPU recipe

model:
  size: 96                 # network input width = height, pixels
  width: 0.125             # width multiplier of the conv filters

data:
  scenes:
    count: 40              # scenes rendered
    width: 128             # image width, pixels
    height: 128            # image height, pixels
    split: [0.6, 0.2, 0.2] # train / val / test fractions

train:
  epochs: 2                # passes over the training images
  batch_size: 8            # images per optimizer step
  eval_every: 0            # no validation mAP checks: keep the last epoch
  checkpoint_every: 1      # epochs between checkpoints
  threads: 1               # torch threads per process

eval:
  draw: 4                  # test images drawn with their predicted boxes

quantize:
  calibration_images: 4    # training images the feature maps' exponents are chosen on

export:
  hls:
    vectors: 16            # a smoke run's layer vectors: enough to pin every reading, fewer weight words

verify:
  sqnr_images: 4           # test images of the SQNR table and the profiling plot

gate:
  max_deployed_drop: 1.0   # verify: largest accepted drop from the float model (noise here, see above)
