# Chain-code shape classifier of de la Fuente et al. 2010 (seed 000), the paper's configuration.
#
# A camera image of wooden pieces is colour-filtered for the one red piece; the contour of
# its top face is traced as a 4-connected crack code, cut into 16 parts whose slopes are
# quantised to 32 levels (5-bit codes); a 16-32-4 tan-sigmoid MLP trained by
# back-propagation with early stopping tells square, circle, rectangle and triangle.
#
# Run it (render the data, train, evaluate):
#   toolchain run recipes/chaincode-mlp.yaml
# One stage at a time, into the same folder:
#   toolchain data recipes/chaincode-mlp.yaml --out exports/chaincode-mlp
#   toolchain train recipes/chaincode-mlp.yaml --out exports/chaincode-mlp
#   toolchain eval recipes/chaincode-mlp.yaml --out exports/chaincode-mlp
# Override any key on the command line:
#   toolchain run recipes/chaincode-mlp.yaml train.optimizer=adam train.lr=0.01 features.encoding=difference
# Your own photos (one folder per class) instead of rendered scenes:
#   toolchain run recipes/chaincode-mlp.yaml data.path=/path/to/photos
#   toolchain eval recipes/chaincode-mlp.yaml --data /path/to/more/photos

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
  clean_up: 3              # kernel size of a morphological open then close on the mask; 0 = none
  min_area: 150            # smallest object region in pixels; a smaller or no region is a reported miss
  parts: 16                # sub-sequences the crack code is cut into = network inputs
  levels: 32               # slope quantisation levels (32 = 5-bit input codes)
  encoding: absolute       # absolute slopes, or difference (turn angles: rotation-invariant)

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
  checkpoint_every: 200    # epochs between checkpoints; a stopped run resumes from the last one
