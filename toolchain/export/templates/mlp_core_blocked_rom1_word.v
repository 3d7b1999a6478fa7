            wire [ROM1_BITS-1:0] w = rom1_row[j*ROM1_BITS +: ROM1_BITS];
