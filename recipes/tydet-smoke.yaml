# A few seconds of seed 001's TYDET compression (drop a head, prune channels, fine-tune), for the test suite.
#
# Everything is recipes/yolov3-tiny-smoke.yaml (base: below) but a prune section: the 26 x 26
# head is dropped, a third of the prunable channels goes by the gamma rule (a tiny network
# trained for seconds has no channel under the paper's a/b thresholds), then one epoch of
# fine-tuning; its gate checks that the pruned model's files are made and scored, not that
# they are good (benchmarks/tydet_cpu.py does that).
#
# Run it:
#   toolchain run recipes/tydet-smoke.yaml
# Override example (the paper's a/b rule instead):
#   toolchain prune recipes/tydet-smoke.yaml prune.rule=ab

base: yolov3-tiny-smoke.yaml   # every key not set here comes from the detector smoke recipe

model:
  width: 0.25              # width multiplier of the conv filters (16 to 256 channels: something to prune)

train:
  sparsity: 0.001          # L1 penalty on the BN scales during training

prune:
  drop_heads: [1]          # drop the 26 x 26 head and its branch
  rule: gamma              # network slimming's rule: a global percentile of |gamma|
  percentile: 30.0         # the lowest 30% of the prunable channels go
  epochs: 1                # fine-tuning epochs

gate:
  min_map50: 0.0           # lowest accepted test mAP@0.5 (a smoke run: the files must exist and be scored)
  max_drop: 1.0            # largest accepted drop from the trained model
