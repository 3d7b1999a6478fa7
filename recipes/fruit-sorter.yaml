# Fruit sorter of seed 002: an FPGA recognises 13 kinds of fruit without a neural network.
#
# A camera above a sorting platform takes the empty platform (the background frame), then
# the same view with fruits on it. In integers, as the FPGA computes it: the Y channel of
# both, the difference against the background and a threshold, 3x3 erosion and dilation,
# touching fruits split by erosion and grown back, objects by a raster scan, and per object
# the colour (hue, saturation, value of the mean colour, measured against the platform
# under the object so the light's level and colour cancel) and the shape (roundness
# O = 4 pi S / L^2 with L the crack count x pi/4, eccentricity, body ratio). A threshold
# classifier learns per kind and feature an interval from the training split (the paper's
# Tables 2 and 3); the most intervals hit wins, ties to the first kind. The intervals are
# exported as threshold ROMs (COE/MEM/MIF), C header and VHDL package and checked bit-true
# from those files against an accuracy gate.
#
# Run it all (render the scenes, train, evaluate, quantize, export, verify):
#   toolchain run recipes/fruit-sorter.yaml
# One stage at a time, into the same folder:
#   toolchain data recipes/fruit-sorter.yaml --out exports/fruit-sorter
#   toolchain train recipes/fruit-sorter.yaml --out exports/fruit-sorter
#   toolchain eval recipes/fruit-sorter.yaml --out exports/fruit-sorter
#   toolchain quantize recipes/fruit-sorter.yaml --out exports/fruit-sorter
#   toolchain export recipes/fruit-sorter.yaml --out exports/fruit-sorter
#   toolchain verify recipes/fruit-sorter.yaml --out exports/fruit-sorter
# Override any key on the command line (the paper's raw colour, no splitting of touching fruits):
#   toolchain run recipes/fruit-sorter.yaml features.light=none features.separation=0
# Your own scene pairs (layout in datasets/README.md) instead of rendered ones:
#   toolchain run recipes/fruit-sorter.yaml data.path=/path/to/scenes
#   toolchain verify recipes/fruit-sorter.yaml --data /path/to/more/scenes

task: fruit_sorter         # which pipeline the recipe drives
seed: 0                    # seed of the scene generator and of the split
workers: 0                 # processes for rendering and for the front end; 0 = one per CPU core

data:
  path: null               # folder of scene folders (background + frame + labels.json); null = render below
  # fruit kinds in class order (the classifier's outputs, the threshold ROMs' rows):
  kinds: [red_apple, green_apple, banana, yellow_mango, green_mango, green_pear, yellow_pear, orange, dragon_fruit, grape, kiwifruit, fig, mangosteen]  # class order
  split: [0.6, 0.2, 0.2]   # train / validation / test fractions, by scene
  test_path: null          # a folder that is the test split whole (then the split's test fraction is 0)
  scenes:
    count: 500             # scene pairs rendered (about 1250 fruits)
    width: 320             # frame width, pixels
    height: 240            # frame height, pixels
    per_scene: [1, 4]      # fewest and most fruits per scene
    touching: 0.2          # fraction of scenes whose fruits touch each other
    style: lab             # look: lab (training) or shifted (other light, camera, belt wear)

features:
  threshold: 25            # foreground where |Y_frame - Y_background| * 256 > threshold * Y_background
  erosions: 2              # 3x3 erosions of the foreground mask (noise)
  dilations: 2             # 3x3 dilations after them
  min_area: 60             # smallest object, pixels
  fraction_bits: 8         # fraction bits of roundness, eccentricity, body ratio (256 = 1.0)
  separation: 16           # touching fruits: the deepest erosion level of split; 0 = plain objects (the paper's)
  split: dynamics          # dynamics (a core per lasting branch of the erosion tree) or depth (one erosion depth)
  dynamic: 2               # levels a branch must last to be a fruit of its own (split: dynamics)
  distance: octagon        # erosion of split dynamics: octagon (cross and square in turn) or square
  core: 5                  # erosion level a branch must reach to be a fruit of its own (a bract cut off does not)
  join: 60                 # rejoin touching pieces whose neck reaches this % of the thinner one's depth and whose colours are alike; 0 = off
  join_hue: 8              # most hue difference (degrees) of pieces to join
  join_saturation: 12      # most saturation difference (0..255)
  join_value: 16           # most value difference (0..255)
  light: platform          # colour against the platform under the object (platform) or raw (none)
  platform: [208, 204, 196]   # R, G, B of the platform under the reference light
  drift: outside           # also correct the light change between background and frame (outside) or not (none)
  shadow_depth: 144        # darker by at most this / 256 with the background's chromaticity: shadow; 0 = off
  shadow_chroma: 16        # how far (in 1/256) a shadow's chromaticity may move
  shadow_radius: 1         # window of the shadow test's chromaticity: 1 = 3x3 sums, 2 = 5x5
  reclaim: 6               # steps around each object where a "shadow" pixel nearer the object's chromaticity joins it; 0 = off
  smooth: 1                # 1: foreground and shadow tests on 3x3 sums of Y; 0: per pixel
  rim: 3                   # outer pixel rings of each object left out of its colour sums
  colour: 24               # foreground also where the chromaticity changes by more than this / 256; 0 = off

train:
  rule: nearest            # nearest: the kind whose intervals lie nearest (in interval widths); priority: the paper's votes
  bounds: learned          # learned: quantiles, then each bound moved where more training fruits are named right; quantile: the paper's
  passes: 3                # rounds of bound moves (bounds: learned)
  trim: 0.01               # fraction of a kind's training values left out at each end
  margin: 0.15             # interval widened by this fraction of its width on each side
  baselines: true          # also fit cv2.ml's decision tree and k-nearest neighbours
  tree_depth: 8            # depth of the decision tree baseline
  neighbours: 3            # k of the k-nearest-neighbour baseline

quantize:
  feature_bits: 12         # word length of a feature and of a threshold ROM field (unsigned)

export:
  layout: blocked          # threshold ROM: blocked (one wide word per kind) or flat (one word per bound)
  formats: [coe, mem, mif, c, vhdl]   # files to write
  test_vectors: 200        # test-split fruits written as feature words with their expected class

verify:
  source: coe              # which files the threshold ROMs are read from: coe, mem, mif, c or vhdl

limits:
  image_pixels: 50000000   # largest frame accepted (width x height, from the file's header)

gate:
  min_deployed_accuracy: 0.95   # lowest accepted deployed accuracy over every labelled fruit
  max_drop: 0.0            # largest accepted drop from the trained classifier to the deployed one
  min_agreement: 1.0       # lowest accepted fraction of fruits the export answers as the trained one
