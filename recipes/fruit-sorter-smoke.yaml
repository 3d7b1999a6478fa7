# A small, fast run of the whole fruit-sorter flow (seed 002) and its accuracy gate, for CI.
#
# Everything is recipes/fruit-sorter.yaml (base: below) but fewer scenes, so data -> train
# -> eval -> quantize -> export -> verify takes seconds. The test suite runs it; if the
# deployed (bit-true) accuracy falls below the gate, or the exported classifier answers one
# fruit unlike the trained one, verify exits 1 and the build fails.
#
# Run it:
#   toolchain run recipes/fruit-sorter-smoke.yaml
# Override example (the paper's raw colour):
#   toolchain run recipes/fruit-sorter-smoke.yaml features.light=none

base: fruit-sorter.yaml    # every key not set here comes from this recipe

data:
  scenes:
    count: 120             # scene pairs rendered (about 300 fruits)

export:
  test_vectors: 40         # test-split fruits written as feature words with their expected class

gate:
  min_deployed_accuracy: 0.85   # lowest accepted deployed accuracy on the 24 test scenes
