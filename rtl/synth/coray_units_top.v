// The FP units alone, with registered inputs from a shift register (nothing folds) and an
// XOR-folded output, to measure their clock.
module coray_units_top(input clk, input din, output reg dout);
  reg [63:0] sh;
  always @(posedge clk) sh <= {sh[62:0], din};
  wire [31:0] ya, ym, yr;
  coray_fadd u_a(.clk(clk), .a(sh[31:0]), .b(sh[63:32]), .y(ya));
  coray_fmul u_m(.clk(clk), .a(sh[31:0]), .b(sh[63:32]), .y(ym));
  coray_frcp u_r(.clk(clk), .a(sh[31:0]), .y(yr));
  always @(posedge clk) dout <= ^{ya, ym, yr};
endmodule
