    // ROM1 flat: word i*HIDDEN + j is the weight from input i to hidden j; one read port per MAC (below)
