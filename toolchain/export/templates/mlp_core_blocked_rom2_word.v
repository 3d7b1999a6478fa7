            wire [ROM2_BITS-1:0] w = rom2_row[k*ROM2_BITS +: ROM2_BITS];
