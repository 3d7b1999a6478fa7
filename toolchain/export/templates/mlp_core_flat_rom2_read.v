    // ROM2 flat: word j*OUTPUTS + k is the weight from hidden j to output k; one read port per MAC (below)
