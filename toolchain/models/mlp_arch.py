"""The chain-code MLP's hidden activations by name, without torch.

A recipe (`model.activation`) and a checkpoint's saved architecture name the activation by
MATLAB's name; `models/mlp.py` maps each to torch's function, `hw/mlp_core.py` fills ROM3
with it. The recipe's schema offers these names without loading torch.
"""

ACTIVATIONS = {"tansig": "tanh", "logsig": "sigmoid"}     # MATLAB's name: torch's function of that name
