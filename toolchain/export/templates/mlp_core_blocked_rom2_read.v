    // ROM2 blocked: one word per hidden neuron, output k at bits [k*ROM2_BITS +: ROM2_BITS]
    reg [ROM2_WIDTH-1:0] rom2_row;
    always @(posedge clk) begin
        if (read_on)
            rom2_row <= rom2[read_j];
    end
