            reg [ROM1_BITS-1:0] w;
            always @(posedge clk) begin
                if (start | take)
                    w <= rom1[row1 * HIDDEN + j];
            end
