// A synthesis wrapper for measuring coray_core on an FPGA: the core's wide buses would need
// ~600 pins, so every input is driven from a shift register fed by one pin (each bit a
// distinct flip-flop, so nothing folds to a constant) and every output is folded by XOR, over
// two registered stages, into one pin (so no logic is optimised away). The wrapper adds about
// 700 flip-flops and a few hundred LUTs; docs/fpga.md reports the core with it.
`default_nettype none
module coray_synth_top #(
    parameter N = 2,
    parameter RAY_CAP = 512,
    parameter MUL3 = 0
) (
    input wire clk,
    input wire din,
    output reg dout
);
    localparam IN_BITS = 2 + 32 + 1 + 256;
    reg [IN_BITS-1:0] sh;
    always @(posedge clk) sh <= {sh[IN_BITS-2:0], din};

    wire busy, done, rd_req, wr_en, batch_done;
    wire [7:0] status;
    wire [31:0] err_batch, err_value, wr_index;
    wire [15:0] cap_pipelines;
    wire [31:0] cap_rays;
    wire [7:0] cap_rb, cap_tb;
    wire [29:0] rd0_line, rd1_line;
    wire [127:0] wr_data;
    wire [47:0] c0, c1, c2, c3, c4, tests;
    coray_core #(.N(N), .RAY_CAP(RAY_CAP), .MUL3(MUL3)) core (
        .clk(clk),
        .rst(sh[0]),
        .start(sh[1]),
        .task_words(sh[33:2]),
        .busy(busy),
        .done(done),
        .status(status),
        .err_batch(err_batch),
        .err_value(err_value),
        .cap_pipelines(cap_pipelines),
        .cap_rays(cap_rays),
        .cap_ray_bundle(cap_rb),
        .cap_tri_bundle(cap_tb),
        .cap_ftz(),
        .cap_frac(),
        .rd_req(rd_req),
        .rd0_line(rd0_line),
        .rd1_line(rd1_line),
        .rd_valid(sh[34]),
        .rd0_data(sh[162:35]),
        .rd1_data(sh[290:163]),
        .wr_en(wr_en),
        .wr_index(wr_index),
        .wr_data(wr_data),
        .cyc_decode(c0),
        .cyc_rays(c1),
        .cyc_tris(c2),
        .cyc_drain(c3),
        .cyc_write(c4),
        .tests(tests),
        .batch_done(batch_done)
    );
    // The fold in two registered stages (16-bit XORs, then theirs), so that the wrapper's own
    // XOR tree over ~700 bits (five LUT levels in one cycle) does not set the clock it measures:
    // it did, at 96.8 MHz, once the core's paths were shorter.
    localparam OUT_BITS = 5 + 8 + 3 * 32 + 2 * 30 + 128 + 6 * 48;
    localparam CHUNKS = (OUT_BITS + 15) / 16;
    wire [16*CHUNKS-1:0] outs = {{(16 * CHUNKS - OUT_BITS){1'b0}}, busy, done, rd_req, wr_en, batch_done,
        status, err_batch, err_value, wr_index, rd0_line, rd1_line, wr_data, c0, c1, c2, c3, c4, tests};
    reg [CHUNKS-1:0] fold;
    integer i;
    always @(posedge clk) begin
        for (i = 0; i < CHUNKS; i = i + 1) fold[i] <= ^outs[16*i+:16];
        dout <= ^fold;
    end
endmodule
`default_nettype wire
