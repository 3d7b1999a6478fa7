# TYDET (seed 001) on a 2-core CPU: the CPU recipe's YOLOv3-tiny, trained with sparsity,
# channel-pruned by the BN layers, then fine-tuned.
#
# Everything is recipes/yolov3-tiny-cpu.yaml (base: below) but the L1 penalty on the BN
# scales during training and the prune section. `toolchain run` does data, train, prune
# (head contributions, prune, fine-tune) and eval in about half an hour here; the README's
# Figures give what it reaches beside the CPU recipe. Both heads are kept: on these scenes
# dropping the 16 x 16 head costs 0.34 of val mAP@0.5 (the head table `prune` prints), more
# than six epochs of fine-tuning won back (prune.drop_heads: [1] tries it).
#
# Run it:
#   toolchain run recipes/tydet-cpu.yaml
# Override example (the paper's a/b thresholds instead of a percentile of |a|):
#   toolchain prune recipes/tydet-cpu.yaml prune.rule=ab

base: yolov3-tiny-cpu.yaml # every key not set here comes from the CPU recipe

train:
  sparsity: 0.01           # L1 penalty on the BN scales: the channels that do not matter fall towards 0

prune:
  rule: a                  # channels go by their |a| = |gamma| / sqrt(var + eps)
  scope: layer             # each prunable layer loses its own lowest share, so the wide early layers thin too
  percentile: 47.0         # that share: 47% of each layer's channels (kept counts rounded up to tiles of 8)
  epochs: 10               # fine-tuning epochs of the pruned model
  lr_scale: 0.5            # fine-tuning learning rate, fraction of train.lr

gate:
  min_map50: 0.9           # lowest accepted test mAP@0.5 of the fine-tuned model
  max_drop: 0.03           # largest accepted drop from the trained model
