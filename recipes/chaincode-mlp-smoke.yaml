# A small, fast run of the whole chain-code flow (seed 000) and its accuracy gate, for CI.
#
# Everything is recipes/chaincode-mlp.yaml (base: below) but a smaller dataset and fewer
# epochs, so data -> train -> eval -> quantize -> export -> verify takes seconds. The test
# suite runs it; if the deployed (bit-true) accuracy falls below the gate, verify exits 1
# and the build fails.
#
# Run it:
#   toolchain run recipes/chaincode-mlp-smoke.yaml
# Override example (a ROM1 of 3 bits fails the gate):
#   toolchain run recipes/chaincode-mlp-smoke.yaml hardware.rom1_bits=3

base: chaincode-mlp.yaml   # every key not set here comes from this recipe

data:
  scenes:
    per_class: 50          # scenes rendered per class (200 images)
    width: 240             # image width, pixels
    height: 180            # image height, pixels

train:
  epochs: 1500             # most epochs
  origin_shifts: 3         # extra copies of each training contour cut from random start points

export:
  test_vectors: 20         # test-split samples written as bus words with their expected class code

gate:
  min_deployed_accuracy: 0.9    # lowest accepted deployed accuracy on the 40 test images
  max_drop: 0.03           # largest accepted drop from float (one image of 40 is 0.025)
