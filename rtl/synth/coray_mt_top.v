// One Moller-Trumbore pipeline alone (coray_mt), its inputs from a shift register fed by one
// pin and its outputs XOR-folded into one registered pin, to measure its clock apart from the
// core's control and memories. MUL3 as in coray_mt.
module coray_mt_top #(
    parameter MUL3 = 0
) (
    input wire clk,
    input wire din,
    output reg dout
);
    localparam BITS = 1 + 16 + 256 + 288;
    reg [BITS-1:0] sh;
    always @(posedge clk) sh <= {sh[BITS-2:0], din};
    wire out_valid, out_hit;
    wire [15:0] out_tag;
    wire [31:0] out_t, out_u, out_v;
    coray_mt #(.TAGW(16), .MUL3(MUL3)) mt (
        .clk(clk),
        .in_valid(sh[0]),
        .in_tag(sh[16:1]),
        .ray(sh[272:17]),
        .tria(sh[560:273]),
        .out_valid(out_valid),
        .out_tag(out_tag),
        .out_hit(out_hit),
        .out_t(out_t),
        .out_u(out_u),
        .out_v(out_v)
    );
    always @(posedge clk) dout <= ^{out_valid, out_tag, out_hit, out_t, out_u, out_v};
endmodule
