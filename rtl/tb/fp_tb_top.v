// Test top for the floating-point units: every unit sees the same operands each cycle.
`include "coray_defs.vh"
module fp_tb_top (
    input wire clk,
    input wire [31:0] a,
    input wire [31:0] b,
    output wire [31:0] add_y,
    output wire [31:0] mul_y,
    output wire [31:0] mul3_y,
    output wire [31:0] rcp_y,
    output wire le,
    output wire le_reg,             // coray_fle_reg: a <= b of the cycle before
    output wire [31:0] round_y,     // CORAY_NARROW: a rounded to the narrow format (1 cycle)
    // The units' latencies, so that the C++ side need not repeat them.
    output wire [7:0] lat_add,
    output wire [7:0] lat_mul,
    output wire [7:0] lat_rcp,
    output wire [7:0] lat_round
);
    assign lat_add = `FADD_LAT;
    assign lat_mul = `FMUL_LAT;
    assign lat_rcp = `FRCP_LAT;
    assign lat_round = `NR_LAT;
    coray_fadd u_add (.clk(clk), .a(a), .b(b), .y(add_y));
    coray_fmul u_mul (.clk(clk), .a(a), .b(b), .y(mul_y));
    // The three-DSP-block mantissa product (the same results, the same latency).
    coray_fmul #(.DSPS(3)) u_mul3 (.clk(clk), .a(a), .b(b), .y(mul3_y));
    coray_frcp u_rcp (.clk(clk), .a(a), .y(rcp_y));
    coray_fle u_le (.a(a), .b(b), .le(le));
    coray_fle_reg u_le_reg (.clk(clk), .a(a), .b(b), .le(le_reg));
`ifdef CORAY_NARROW
    coray_nround #(.F(`CORAY_FRAC)) u_round (.clk(clk), .a(a), .y(round_y));
`else
    assign round_y = 32'b0;
`endif
endmodule
