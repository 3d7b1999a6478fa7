    // ROM1 blocked: one word per input, hidden j at bits [j*ROM1_BITS +: ROM1_BITS]; one read feeds every MAC
    reg [ROM1_WIDTH-1:0] rom1_row;
    always @(posedge clk) begin
        if (start | take)
            rom1_row <= rom1[row1];
    end
