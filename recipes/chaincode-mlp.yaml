# Chain-code shape classifier of de la Fuente et al. 2010 (seed 000), the paper's configuration.
#
# A camera image of wooden pieces is colour-filtered for the one red piece; the contour of
# its top face is traced as a 4-connected crack code, cut into 16 parts whose slopes are
# quantised to 32 levels (5-bit codes); a 16-32-4 tan-sigmoid MLP trained by
# back-propagation (gradient descent, MSE, 60/20/20 split with early stopping) tells square,
# circle, rectangle and triangle. Two choices go beyond the paper because they generalise
# better (benchmarks/chaincode_accuracy.py): the slopes are sent as turn angles
# (features.encoding=difference) and training sees each contour cut from several start
# points (train.origin_shifts). The paper's absolute slopes: features.encoding=absolute
# train.origin_shifts=0.
#
# The trained network is quantized to dynamic fixed point for the paper's MLP core (ROM1
# 512 x 12 bits, ROM2 128 x 8, ROM3 256 x 8 tan-sigmoid, 52 cycles), exported as ROM images
# and headers, and checked bit-true from the exported files against an accuracy gate.
#
# Run it all (render the data, train, evaluate, quantize, export, verify):
#   toolchain run recipes/chaincode-mlp.yaml
# One stage at a time, into the same folder:
#   toolchain data recipes/chaincode-mlp.yaml --out exports/chaincode-mlp
#   toolchain train recipes/chaincode-mlp.yaml --out exports/chaincode-mlp
#   toolchain eval recipes/chaincode-mlp.yaml --out exports/chaincode-mlp
#   toolchain quantize recipes/chaincode-mlp.yaml --out exports/chaincode-mlp
#   toolchain export recipes/chaincode-mlp.yaml --out exports/chaincode-mlp
#   toolchain verify recipes/chaincode-mlp.yaml --out exports/chaincode-mlp
# Override any key on the command line:
#   toolchain run recipes/chaincode-mlp.yaml train.optimizer=adam train.lr=0.01 features.encoding=absolute
# Your own photos (one folder per class) instead of rendered scenes:
#   toolchain run recipes/chaincode-mlp.yaml data.path=/path/to/photos
#   toolchain eval recipes/chaincode-mlp.yaml --data /path/to/more/photos
#   toolchain verify recipes/chaincode-mlp.yaml --data /path/to/more/photos
# Narrower words (the deployed accuracy against word lengths: benchmarks/mlp_word_lengths.py):
#   toolchain run recipes/chaincode-mlp.yaml hardware.rom1_bits=8 hardware.lut_bits=6

task: chaincode            # pipeline: chaincode (crack-code slopes -> MLP)
seed: 0                    # seed of the scene generator, the split and the weight initialisation
device: cpu                # torch device for training: cpu, cuda or cuda:N (--device does the same)
workers: 0                 # processes for rendering and pre-processing; 0 = one per CPU core

data:
  path: null               # folder with one sub-folder of images per class; null = render the scenes below
  classes: [square, circle, rectangle, triangle]   # class names in output order; also the class folder names
  split: [0.6, 0.2, 0.2]   # train / validation (early stopping) / test fractions, per class, as in the paper
  scenes:                  # the synthetic scene generator, used when data.path is null
    per_class: 600         # scenes rendered per class
    width: 320             # image width, pixels
    height: 240            # image height, pixels
    target: red            # paint of the one target piece per scene: red, green, blue, yellow, violet, white
    distractors: [1, 4]    # fewest and most distractor pieces of other colours per scene
    style: lab             # lab (the training look) or shifted (other tables, light, camera; for generalisation)

features:
  colour:                  # the colour filter that selects the target piece's top face
    space: hsv             # colour space of the bounds: hsv or rgb
    lower: [170, 70, 30]   # lower bounds (HSV: H 0-179, S, V 0-255); a lower hue above the upper one wraps through 0, as red needs
    upper: [8, 255, 255]   # upper bounds, same units
    relative_value: 0.75   # keep pixels at least this fraction as bright as the brightest match nearby (drops the darker side faces); 0 = off
    relative_radius: 12    # radius of "nearby" for relative_value, pixels
  clean_up: 5              # kernel size of a morphological open then close on the mask (removes thin side-face slivers); 0 = none
  min_area: 150            # smallest object region in pixels; a smaller or no region is a reported miss
  parts: 16                # sub-sequences the crack code is cut into = network inputs
  levels: 32               # slope quantisation levels (32 = 5-bit input codes)
  encoding: difference     # difference (turn angles: rotation-invariant; wins the benchmark) or absolute (the paper's slopes)

model:
  hidden: 32               # hidden neurons
  activation: tansig       # hidden activation: tansig (tanh) or logsig; the outputs are linear
  init: nguyen_widrow      # hidden-layer initialisation: nguyen_widrow (MATLAB's initnw) or uniform

train:
  optimizer: gd            # gd (gradient descent with momentum, as in the paper) or adam
  lr: 0.1                  # learning rate
  momentum: 0.95           # momentum of gd (ignored by adam)
  weight_decay: 0.0        # L2 weight decay
  loss: mse                # mse on one-hot targets (the paper's) or cross_entropy
  epochs: 6000             # most epochs (full passes over the training split)
  batch_size: 0            # samples per step; 0 = the whole training split at once (batch training)
  patience: 500            # stop after this many epochs without a better validation loss
  min_delta: 0.0           # how much lower a validation loss must be to count as better; 0 = any
  origin_shifts: 7         # extra copies of each training contour cut from random start points (the origin wanders on level edges); 0 = none
  checkpoint_every: 200    # epochs between checkpoints; a stopped run resumes from the last one

hardware:                  # the MLP core of seed 000 (defaults: the paper's word lengths)
  input_bits: 5            # bits of an input code on the bus; 2^input_bits must equal features.levels
  rom1_bits: 12            # ROM1 word: hidden-layer weights (512 = 16 blocks of 32)
  bias1_bits: 16           # hidden-layer bias words, pre-loaded into the MACs
  acc1_bits: 24            # hidden MAC accumulators
  lut_address_bits: 8      # ROM3 address: the hidden sum after its shift and saturation (256 entries)
  lut_bits: 8              # ROM3 word: the pre-computed tan-sigmoid
  rom2_bits: 8             # ROM2 word: output-layer weights (128 = 32 blocks of 4)
  bias2_bits: 16           # output-layer bias words
  acc2_bits: 24            # output MAC accumulators
  clock_mhz: 100.0         # core clock, for the reported latency (52 cycles = 0.52 us at 100 MHz)

quantize:                  # dynamic fixed point: a power-of-two exponent per tensor (seed 001's argmin)
  norm: l2                 # error norm the exponent search minimises: l1, l2 or linf
  rounding: half_up        # default rounding: floor, half_up (add half then shift, as the hardware), half_even, toward_zero
  overflow: saturate       # default overflow: saturate or wrap
  tensors: {}              # per-tensor overrides, e.g. {acc1: {overflow: wrap}, address: {rounding: floor}, rom1: {exp: 10}}

qat:                       # fine-tuning of the quantized core in its own arithmetic (toolchain qat), after quantize
  epochs: 0                # passes over the training split; 0 = none (the 12-bit ROMs lose nothing); 20 at 3-bit ROMs
  lr: 0.001                # Adam's learning rate on the weights' and biases' real values
  batch_size: 64           # samples per step
  checkpoint_every: 1      # epochs between checkpoints (a stopped run resumes from the last)

export:                    # hardware files written into <out>/export/
  layout: blocked          # weight ROMs: blocked (one wide word per input, as the paper) or flat (one word per weight)
  formats: [coe, mem, mif, c, vhdl]   # Xilinx COE, Verilog $readmemh MEM, Intel MIF, C header, VHDL package
  test_vectors: 200        # test-split samples written as 8-bit bus words with the expected class code
  coverage_vectors: 64     # then at most this many chosen so that each usual hardware mistake changes an answer
  rtl: true                # also the reference Verilog core (<name>_core.v) and its self-checking test bench

verify:                    # the bit-true check, from the exported files
  source: coe              # the engine on the ROMs from coe, mem, mif, c or vhdl files; rtl = the Verilog core in Icarus

limits:                    # sizes checked before anything is allocated (a bad or hostile file fails with one line)
  image_pixels: 50000000   # largest image accepted, width x height from its header; larger ones are reported and skipped

gate:                      # verify exits 1 when the deployed accuracy fails either bound
  min_deployed_accuracy: 0.95   # lowest accepted deployed (bit-true) accuracy on the test split
  max_drop: 0.005          # largest accepted drop from float to deployed accuracy
