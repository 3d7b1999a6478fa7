            reg [ROM2_BITS-1:0] w;
            always @(posedge clk) begin
                if (read_on)
                    w <= rom2[read_j * OUTPUTS + k];
            end
