// IEEE-754 single-precision units for the coray co-processor: add, multiply, reciprocal and
// the compare used by Moller-Trumbore. Every unit is fully pipelined (one operation per cycle,
// a fixed latency from coray_defs.vh) and exact: round to nearest, ties to even. A NaN result
// is always the quiet NaN 0x7FC00000 (the payload is not propagated; no caller looks at it).
// No exception flags.
//
// Subnormals: by default they are supported as operands and results (gradual underflow), so
// results equal an IEEE host's bit for bit. Defining CORAY_FTZ builds the cheaper variant that
// treats subnormal operands as zero and flushes subnormal results to zero (keeping the sign),
// as x86's DAZ and FTZ modes do; docs/fpga.md measures what it saves.
`include "coray_defs.vh"
`default_nettype none

// Leading zeros of a W-bit value (W when zero).
module coray_lzc #(parameter W = 8, parameter NW = 6) (input wire [W-1:0] x, output reg [NW-1:0] n);
    localparam [NW-1:0] WN = W[NW-1:0];
    integer i;
    reg found;
    always @(*) begin
        n = WN;
        found = 1'b0;
        for (i = W - 1; i >= 0; i = i - 1)
            if (!found && x[i]) begin
                n = WN - 1'b1 - i[NW-1:0];
                found = 1'b1;
            end
    end
endmodule

// y = a + b, `FADD_LAT cycles later (CORAY_FP_INREG: the operands registered first, one cycle
// more, so that the route from the unit that made them is a path of its own).
module coray_fadd (
    input wire clk,
    input wire [31:0] a,
    input wire [31:0] b,
    output wire [31:0] y
);
    wire [63:0] ab;
    coray_delay #(.W(64), .D(`FP_IN)) dl_in (.clk(clk), .d({b, a}), .q(ab));
`ifdef CORAY_NARROW
    coray_nadd_core #(.F(`CORAY_FRAC)) u (.clk(clk), .a(ab[31:0]), .b(ab[63:32]), .y(y));
`else
    coray_fadd_core u (.clk(clk), .a(ab[31:0]), .b(ab[63:32]), .y(y));
`endif
endmodule

// The adder itself: `FADD_LAT - `FP_IN cycles.
module coray_fadd_core (
    input wire clk,
    input wire [31:0] a,
    input wire [31:0] b,
    output wire [31:0] y
);
    localparam FTZ = `CORAY_FTZ_BIT;
    // Stage 1: unpack, order by magnitude, classify (with FTZ, subnormal operands are zeros).
    wire [31:0] ai = FTZ && a[30:23] == 0 ? {a[31], 31'b0} : a;
    wire [31:0] bi = FTZ && b[30:23] == 0 ? {b[31], 31'b0} : b;
    wire a_nan = ai[30:23] == 8'hff && ai[22:0] != 0;
    wire b_nan = bi[30:23] == 8'hff && bi[22:0] != 0;
    wire a_inf = ai[30:23] == 8'hff && ai[22:0] == 0;
    wire b_inf = bi[30:23] == 8'hff && bi[22:0] == 0;
    // The order and the exponents from the raw operands: a flushed subnormal keeps its zero
    // exponent field, and the order of two flushed ones does not change the (zero) result.
    wire swap = b[30:0] > a[30:0];
    wire [31:0] x = swap ? bi : ai;
    wire [31:0] z = swap ? ai : bi;
    // Both exponent differences beside the magnitude compare (not after it): one carry chain
    // deep instead of two.
    wire [7:0] ae = a[30:23] == 0 ? 8'd1 : a[30:23];
    wire [7:0] be = b[30:23] == 0 ? 8'd1 : b[30:23];
    wire [7:0] d_ab = ae - be, d_ba = be - ae;
    wire [7:0] d = swap ? d_ba : d_ab;
    wire [7:0] xe = swap ? be : ae;
    reg [23:0] s1_xm, s1_zm;
    reg [7:0] s1_xe;
    reg [4:0] s1_d;
    reg s1_sub, s1_sign, s1_nan, s1_inf, s1_inf_sign;
    always @(posedge clk) begin
        s1_xm <= {x[30:23] != 0, x[22:0]};
        s1_zm <= {z[30:23] != 0, z[22:0]};
        s1_xe <= xe;
        s1_d <= d[7:5] != 0 ? 5'd31 : d[4:0];
        s1_sub <= ai[31] ^ bi[31];
        s1_sign <= x[31];
        s1_nan <= a_nan || b_nan || (a_inf && b_inf && ai[31] != bi[31]);
        s1_inf <= a_inf || b_inf;
        s1_inf_sign <= a_inf ? ai[31] : bi[31];
    end

    // Stage 2: align the smaller operand; 3 extra bits (guard, round, sticky).
    wire [54:0] zsh = {s1_zm, 31'b0} >> s1_d;
    reg [26:0] s2_xx, s2_zx;
    reg [7:0] s2_xe;
    reg s2_sub, s2_sign, s2_nan, s2_inf, s2_inf_sign;
    always @(posedge clk) begin
        s2_xx <= {s1_xm, 3'b000};
        s2_zx <= {zsh[54:29], zsh[28] | (|zsh[27:0])};
        s2_xe <= s1_xe;
        s2_sub <= s1_sub;
        s2_sign <= s1_sign;
        s2_nan <= s1_nan;
        s2_inf <= s1_inf;
        s2_inf_sign <= s1_inf_sign;
    end

    // Stage 3: add or subtract (never negative: x has the larger magnitude).
    // Beside it, from the exponent alone: the largest left shift that keeps the result normal
    // (maxsh = xe - 1) and a mask of the sum's top maxsh bits (all 27 from maxsh = 27 on).
    reg [27:0] s3_sum;
    reg [7:0] s3_xe, s3_maxsh;
    reg [26:0] s3_mask;
    reg s3_sub, s3_sign, s3_nan, s3_inf, s3_inf_sign;
    wire [7:0] maxsh = s2_xe - 8'd1;
    always @(posedge clk) begin
        s3_sum <= s2_sub ? {1'b0, s2_xx} - {1'b0, s2_zx} : {1'b0, s2_xx} + {1'b0, s2_zx};
        s3_xe <= s2_xe;
        s3_maxsh <= maxsh;
        s3_mask <= ~(27'h7ffffff >> maxsh);
        s3_sub <= s2_sub;
        s3_sign <= s2_sign;
        s3_nan <= s2_nan;
        s3_inf <= s2_inf;
        s3_inf_sign <= s2_inf_sign;
    end

    // Stage 4a: how far to normalise (right by one on a carry, else left, but not below the
    // smallest normal exponent: such results are subnormal). The leading zeros are fewer than
    // maxsh exactly when a bit under the mask is set: that test runs beside the count, not
    // after it (for a zero sum the shift does not matter).
    wire [5:0] lz;
    coray_lzc #(.W(48), .NW(6)) lzc (.x({s3_sum[26:0], 21'b0}), .n(lz));
    reg [27:0] s3b_sum;
    reg [7:0] s3b_xe;
    reg [5:0] s3b_sh;
    reg s3b_sub, s3b_sign, s3b_nan, s3b_inf, s3b_inf_sign;
    always @(posedge clk) begin
        s3b_sum <= s3_sum;
        s3b_xe <= s3_xe;
        s3b_sh <= |(s3_sum[26:0] & s3_mask) ? lz : s3_maxsh[5:0];
        s3b_sub <= s3_sub;
        s3b_sign <= s3_sign;
        s3b_nan <= s3_nan;
        s3b_inf <= s3_inf;
        s3b_inf_sign <= s3_inf_sign;
    end

    // Stage 4b: normalise.
    wire [26:0] left = s3b_sum[26:0] << s3b_sh;
    reg [26:0] s4_n;
    reg [7:0] s4_e;
    reg s4_zero, s4_tiny, s4_sub, s4_sign, s4_nan, s4_inf, s4_inf_sign;
    always @(posedge clk) begin
        if (s3b_sum[27]) begin
            s4_n <= {s3b_sum[27:2], s3b_sum[1] | s3b_sum[0]};
            s4_e <= s3b_xe + 8'd1;
        end else begin
            s4_n <= left;
            s4_e <= left[26] ? s3b_xe - {2'b0, s3b_sh} : 8'd0;
        end
        s4_zero <= s3b_sum == 0;
        // A subnormal sum (always exact) is flushed in FTZ mode.
        s4_tiny <= FTZ && !s3b_sum[27] && !left[26];
        s4_sub <= s3b_sub;
        s4_sign <= s3b_sign;
        s4_nan <= s3b_nan;
        s4_inf <= s3b_inf;
        s4_inf_sign <= s3b_inf_sign;
    end

    // Stage 5: round to nearest even and pack; the carry of the rounding increment runs into
    // the exponent (subnormal to normal, or the largest finite to infinity).
    wire inc = s4_n[2] & (s4_n[1] | s4_n[0] | s4_n[3]);
    wire [30:0] pk = {s4_e, s4_n[25:3]} + {30'b0, inc};
    reg [31:0] s5_y;
    always @(posedge clk) begin
        if (s4_nan) s5_y <= 32'h7fc00000;
        else if (s4_inf) s5_y <= {s4_inf_sign, 8'hff, 23'b0};
        else if (s4_zero) s5_y <= {s4_sign & ~s4_sub, 31'b0};
        else if (s4_tiny) s5_y <= {s4_sign, 31'b0};
        else if (s4_e == 8'hff) s5_y <= {s4_sign, 8'hff, 23'b0};
        else s5_y <= {s4_sign, pk};
    end
    assign y = s5_y;
endmodule

// y = a * b, `FMUL_LAT cycles later (CORAY_FP_INREG: the operands registered first).
module coray_fmul #(
    // DSP blocks per mantissa product without CORAY_MUL_DSP4: 2 (the narrow a1 b in LUTs) or
    // 3 (only the 7 x 7 a1 b1 in LUTs); same latency and same results either way.
    parameter DSPS = 2
) (
    input wire clk,
    input wire [31:0] a,
    input wire [31:0] b,
    output wire [31:0] y
);
    wire [63:0] ab;
    coray_delay #(.W(64), .D(`FP_IN)) dl_in (.clk(clk), .d({b, a}), .q(ab));
`ifdef CORAY_NARROW
    coray_nmul_core #(.F(`CORAY_FRAC)) u (.clk(clk), .a(ab[31:0]), .b(ab[63:32]), .y(y));
`else
    coray_fmul_core #(.DSPS(DSPS)) u (.clk(clk), .a(ab[31:0]), .b(ab[63:32]), .y(y));
`endif
endmodule

// The multiplier itself: `FMUL_LAT - `FP_IN cycles.
module coray_fmul_core #(
    parameter DSPS = 2
) (
    input wire clk,
    input wire [31:0] a,
    input wire [31:0] b,
    output wire [31:0] y
);
    localparam FTZ = `CORAY_FTZ_BIT;
    // Stage 1: unpack, classify, exponent sum (biased exponent if the product's top bit is 47).
    wire a_nan = a[30:23] == 8'hff && a[22:0] != 0;
    wire b_nan = b[30:23] == 8'hff && b[22:0] != 0;
    wire a_inf = a[30:23] == 8'hff && a[22:0] == 0;
    wire b_inf = b[30:23] == 8'hff && b[22:0] == 0;
    wire a_zero = FTZ ? a[30:23] == 0 : a[30:0] == 0;
    wire b_zero = FTZ ? b[30:23] == 0 : b[30:0] == 0;
    wire [23:0] am_in = {a[30:23] != 0, a[22:0]}, bm_in = {b[30:23] != 0, b[22:0]};
    reg [23:0] s1_am, s1_bm;
    reg signed [11:0] s1_e;
    reg s1_sign, s1_nan, s1_inf, s1_zero;
    always @(posedge clk) begin
        s1_am <= am_in;
        s1_bm <= bm_in;
        s1_e <= $signed({4'b0, a[30:23] == 0 ? 8'd1 : a[30:23]}) + $signed({4'b0, b[30:23] == 0 ? 8'd1 : b[30:23]})
            - 12'sd126;
        s1_sign <= a[31] ^ b[31];
        s1_nan <= a_nan || b_nan || (a_inf && b_zero) || (b_inf && a_zero);
        s1_inf <= a_inf || b_inf;
        s1_zero <= a_zero || b_zero;
    end

    // Stage 2: the 24 x 24 product.
    reg [47:0] s2_p;
    reg signed [11:0] s2_e;
    reg s2_sign, s2_nan, s2_inf, s2_zero;
`ifdef CORAY_MUL_DSP4
    // As one `*`: Yosys builds it from four 18 x 18 DSP blocks.
    always @(posedge clk) s2_p <= s1_am * s1_bm;
    wire [4:0] fl2 = {s1_sign, s1_nan, s1_inf, s1_zero, 1'b0};
    wire signed [11:0] e2 = s1_e;
`else
    wire [47:0] p_mant;         // the product, registered in the generate block below
    reg [4:0] fl_a, fl_b;
    reg signed [11:0] e_a, e_b;
    // With three 18 x 18 DSP blocks: a = a1 2^17 + a0, b = b1 2^17 + b0 (17 and 7 bits);
    // a b = {a1 b1, a0 b0} + (a0 b1 + a1 b0) 2^17 (a0 b0 < 2^34, so the outer terms do not
    // overlap), with a0 b0, a0 b1 and a1 b0 in DSP blocks and a1 b1 as shift-and-add in LUTs.
    function [13:0] mul7x7(input [6:0] p, input [6:0] q);
        mul7x7 = (((p[0] ? {7'b0, q} : 14'b0) + (p[1] ? {6'b0, q, 1'b0} : 14'b0))
            + ((p[2] ? {5'b0, q, 2'b0} : 14'b0) + (p[3] ? {4'b0, q, 3'b0} : 14'b0)))
            + (((p[4] ? {3'b0, q, 4'b0} : 14'b0) + (p[5] ? {2'b0, q, 5'b0} : 14'b0))
            + (p[6] ? {1'b0, q, 6'b0} : 14'b0));
    endfunction
    // Each DSP block's operands as stage-1 registers of its own, so that they can be placed
    // beside their block: from the shared s1_am and s1_bm, the route into a block and its
    // multiply in one cycle were the pipeline's routed critical path (8.5 ns of routing across
    // the die, 3.9 in the block). Same latency. Each copy is an instance of its own
    // (coray_kreg): Yosys merges flip-flops with equal inputs across the flattened design, and
    // `(* keep *)` did not stop it taking a block's operands from another multiplier's
    // registers with the same operand (the routed critical path again, 6.4 ns across the die).
    // (The third block's copy is in dsp3.)
    wire [16:0] k00_a, k00_b, k01_a;
    wire [6:0] k01_b;
    coray_kreg #(.W(34)) u_k00 (.clk(clk), .d({am_in[16:0], bm_in[16:0]}), .q({k00_a, k00_b}));
    coray_kreg #(.W(24)) u_k01 (.clk(clk), .d({am_in[16:0], bm_in[23:17]}), .q({k01_a, k01_b}));
    generate
        if (DSPS == 3) begin : dsp3
            wire [6:0] k10_a;
            wire [16:0] k10_b;
            coray_kreg #(.W(24)) u_k10 (.clk(clk), .d({am_in[23:17], bm_in[16:0]}), .q({k10_a, k10_b}));
            reg [33:0] d3_00, d3_lo;
            reg [23:0] d3_01, d3_10;
            reg [13:0] d3_11, d3_hi;
            reg [24:0] d3_mid;
            reg [47:0] p;
            assign p_mant = p;
            always @(posedge clk) begin
                // 2a: the partial products.
                d3_00 <= k00_a * k00_b;
                d3_01 <= k01_a * k01_b;
                d3_10 <= k10_a * k10_b;
                d3_11 <= mul7x7(s1_am[23:17], s1_bm[23:17]);
                // 2b: the middle terms.
                d3_mid <= {1'b0, d3_01} + {1'b0, d3_10};
                d3_lo <= d3_00;
                d3_hi <= d3_11;
                // 2c: the product.
                p <= {d3_hi, d3_lo} + {6'b0, d3_mid, 17'b0};
            end
        end
    endgenerate
    // With two 18 x 18 DSP blocks: a = a1 2^17 + a0 (a0 17 bits, a1 7 bits), b likewise;
    // a b = a0 b0 + (a0 b1 + a1 b) 2^17, with a0 b0 and a0 b1 in DSP blocks and the narrow
    // a1 b as shift-and-add in LUTs, in two halves.
    function [27:0] mul4x24(input [3:0] p, input [23:0] q);
        mul4x24 = ((p[0] ? {4'b0, q} : 28'b0) + (p[1] ? {3'b0, q, 1'b0} : 28'b0))
            + ((p[2] ? {2'b0, q, 2'b0} : 28'b0) + (p[3] ? {1'b0, q, 3'b0} : 28'b0));
    endfunction
    generate
        if (DSPS != 3) begin : dsp2
            reg [33:0] m_00, m_lo;
            reg [23:0] m_01;
            reg [27:0] m_1l, m_1h;
            reg [30:0] m_mid;
            reg [47:0] p;
            assign p_mant = p;
            always @(posedge clk) begin
                // 2a: the partial products.
                m_00 <= k00_a * k00_b;
                m_01 <= k01_a * k01_b;
                m_1l <= mul4x24(s1_am[20:17], s1_bm);
                m_1h <= mul4x24({1'b0, s1_am[23:21]}, s1_bm);
                // 2b: the middle terms.
                m_mid <= ({7'b0, m_01} + {3'b0, m_1l}) + {m_1h[26:0], 4'b0};
                m_lo <= m_00;
                // 2c: the product.
                p <= {14'b0, m_lo} + {m_mid, 17'b0};
            end
        end
    endgenerate
    always @(posedge clk) begin
        fl_a <= {s1_sign, s1_nan, s1_inf, s1_zero, 1'b0};
        e_a <= s1_e;
        fl_b <= fl_a;
        e_b <= e_a;
    end
    always @(*) s2_p = p_mant;
    wire [4:0] fl2 = fl_b;
    wire signed [11:0] e2 = e_b;
`endif
    always @(posedge clk) begin
        s2_e <= e2;
        {s2_sign, s2_nan, s2_inf, s2_zero} <= fl2[4:1];
    end

    // Stage 3: normalise to a leading one at bit 47 (subnormal operands leave leading zeros;
    // the product of two normal numbers has at most one).
    wire [5:0] lz_any;
    coray_lzc #(.W(48), .NW(6)) lzc (.x(s2_p), .n(lz_any));
    // (3a: the count, registered; 3: the shift.)
    reg [47:0] s2b_p;
    reg [5:0] s2b_lz;
    reg signed [11:0] s2b_e;
    reg signed [11:0] s2b_k1;   // 1 - s2_e: stage 3b's shift amount less the count
    reg s2b_sign, s2b_nan, s2b_inf, s2b_zero;
    always @(posedge clk) begin
        s2b_p <= s2_p;
        s2b_lz <= FTZ ? {5'b0, ~s2_p[47]} : lz_any;
        s2b_e <= s2_e;
        s2b_k1 <= 12'sd1 - s2_e;
        s2b_sign <= s2_sign;
        s2b_nan <= s2_nan;
        s2b_inf <= s2_inf;
        s2b_zero <= s2_zero;
    end
    reg [47:0] s3_n;
    reg signed [11:0] s3_e;
    // How far a result below the normal range must shift right, k = 1 - s3_e, clamped to 50
    // (found here beside s3_e rather than from it: subtract, clamp and mask in one stage were
    // the pipeline's routed critical path). Only used where s3_e <= 0, that is k >= 1.
    reg [5:0] s3_kc;
    wire signed [11:0] k = s2b_k1 + $signed({6'b0, s2b_lz});
    reg s3_sign, s3_nan, s3_inf, s3_zero;
    always @(posedge clk) begin
        s3_n <= s2b_p << s2b_lz;
        s3_e <= s2b_e - $signed({6'b0, s2b_lz});
        s3_kc <= k > 12'sd50 ? 6'd50 : k[5:0];
        s3_sign <= s2b_sign;
        s3_nan <= s2b_nan;
        s3_inf <= s2b_inf;
        s3_zero <= s2b_zero;
    end

    // Stage 3b: the coarse part of that shift (by a multiple of 8 bits), the mask of the bits
    // the whole shift drops, and whether the result is below the normal range.
    reg [47:0] s3b_n;
    reg [47:0] s3b_dc;          // s3_n >> (k rounded down to a multiple of 8)
    reg signed [11:0] s3b_e;
    reg [2:0] s3b_kf;           // the rest of the shift
    reg [47:0] s3b_m;           // the bits that shift drops: i < k
    reg s3b_sub;                // s3_e <= 0
    reg s3b_sign, s3b_nan, s3b_inf, s3b_zero;
    always @(posedge clk) begin
        s3b_n <= s3_n;
        s3b_dc <= s3_n >> {s3_kc[5:3], 3'b000};
        s3b_e <= s3_e;
        s3b_kf <= s3_kc[2:0];
        s3b_m <= ~({48{1'b1}} << s3_kc);
        s3b_sub <= s3_e <= 0;
        s3b_sign <= s3_sign;
        s3b_nan <= s3_nan;
        s3b_inf <= s3_inf;
        s3b_zero <= s3_zero;
    end

    // Stage 4: such a result is shifted into subnormal position (the fine part of the shift
    // here: the whole shift and the choice in one stage, seven levels of logic from s3b_e, were
    // the pipeline's routed critical path). The bits the shift drops (bit i where k > i) make
    // the sticky bit: found beside the shift, not after it, from a mask made a stage earlier
    // (48 compares of the registered shift amount here, fed by one register across the die,
    // were the critical path before).
    wire [47:0] den = s3b_dc >> s3b_kf;
    wire [47:0] dropped = s3b_n & s3b_m;
    reg [47:0] s4_n;
    reg s4_sticky, s4_over, s4_tiny, s4_e0;
    reg [7:0] s4_e;
    reg s4_sign, s4_nan, s4_inf, s4_zero;
    always @(posedge clk) begin
        if (s3b_sub && !FTZ) begin
            s4_n <= den;
            s4_sticky <= |dropped;
            s4_e <= 8'd0;
        end else begin
            s4_n <= s3b_n;
            s4_sticky <= 1'b0;
            s4_e <= s3b_e[7:0];
        end
        s4_over <= s3b_e >= 12'sd255;
        s4_sign <= s3b_sign;
        s4_nan <= s3b_nan;
        s4_inf <= s3b_inf;
        s4_zero <= s3b_zero;
        // FTZ: a product below the normal range is flushed, unless rounding (at full
        // precision) carries it up to the smallest normal: x86 detects tininess after rounding.
        s4_tiny <= FTZ && s3b_sub;
        s4_e0 <= s3b_e == 0;
    end

    // Stage 5: round to nearest even and pack. The incremented packing is made beside the
    // rounding decision (which needs the OR of 23 bits) and chosen by it, so the carry chain
    // does not wait for that OR.
    wire inc = s4_n[23] & ((|s4_n[22:0]) | s4_sticky | s4_n[24]);
    wire [30:0] pk0 = {s4_e, s4_n[46:24]};
    wire [30:0] pk1 = pk0 + 31'd1;
    wire [30:0] pk = inc ? pk1 : pk0;
    reg [31:0] s5_y;
    always @(posedge clk) begin
        if (s4_nan) s5_y <= 32'h7fc00000;
        else if (s4_inf || s4_over) s5_y <= {s4_sign, 8'hff, 23'b0};
        else if (s4_zero) s5_y <= {s4_sign, 31'b0};
        else if (s4_tiny) s5_y <= {s4_sign, s4_e0 && (&s4_n[46:24]) && inc ? 8'd1 : 8'd0, 23'b0};
        else s5_y <= {s4_sign, pk};
    end
    assign y = s5_y;
endmodule

// y = 1 / a (a true, correctly rounded division), `FRCP_LAT cycles later. The quotient comes
// from a restoring divider, `RCP_PER_STAGE bits per pipeline stage (CORAY_FP_INREG: the
// operand registered first).
module coray_frcp (
    input wire clk,
    input wire [31:0] a,
    output wire [31:0] y
);
    wire [31:0] ar;
    coray_delay #(.W(32), .D(`FP_IN)) dl_in (.clk(clk), .d(a), .q(ar));
`ifdef CORAY_NARROW
    coray_nrcp_core #(.F(`CORAY_FRAC)) u (.clk(clk), .a(ar), .y(y));
`else
    coray_frcp_core u (.clk(clk), .a(ar), .y(y));
`endif
endmodule

// The reciprocal itself: `FRCP_LAT - `FP_IN cycles.
module coray_frcp_core (
    input wire clk,
    input wire [31:0] a,
    output wire [31:0] y
);
    localparam K = `RCP_PER_STAGE;
    localparam STAGES = 24 / K;
    localparam FTZ = `CORAY_FTZ_BIT;

    // Stage 1: unpack, count a subnormal mantissa's leading zeros (FTZ: it is a zero),
    // classify. Whether the mantissa is a power of two is whether one bit of it is set (a
    // shift does not change that), so it is known before the shift.
    wire [23:0] m = {a[30:23] != 0, a[22:0]};
    wire [5:0] lz_any;
    coray_lzc #(.W(48), .NW(6)) lzc (.x({m, 24'b0}), .n(lz_any));
    reg [23:0] s0_m;
    reg [5:0] s0_lz;
    reg signed [11:0] s0_e;
    reg s0_sign, s0_nan, s0_inf, s0_zero, s0_pow2;
    always @(posedge clk) begin
        s0_m <= m;
        s0_lz <= FTZ ? 6'd0 : lz_any;
        // 253 - e, before the normalisation's shift: the biased exponent of 1/a when its
        // mantissa is not a power of two is this plus lz.
        s0_e <= 12'sd253 - $signed({4'b0, a[30:23] == 0 ? 8'd1 : a[30:23]});
        s0_sign <= a[31];
        s0_nan <= a[30:23] == 8'hff && a[22:0] != 0;
        s0_inf <= a[30:23] == 8'hff && a[22:0] == 0;
        s0_zero <= FTZ ? a[30:23] == 0 : a[30:0] == 0;
        s0_pow2 <= FTZ ? a[30:23] != 0 && a[22:0] == 0 : m != 0 && (m & (m - 24'd1)) == 0;
    end

    // Stage 2: normalise (the shift by the leading zeros counted above).
    reg [23:0] s1_d;
    reg signed [11:0] s1_e;
    reg s1_sign, s1_nan, s1_inf, s1_zero, s1_pow2;
    always @(posedge clk) begin
        s1_d <= s0_m << s0_lz;
        s1_e <= s0_e + $signed({6'b0, s0_lz});
        s1_sign <= s0_sign;
        s1_nan <= s0_nan;
        s1_inf <= s0_inf;
        s1_zero <= s0_zero;
        s1_pow2 <= s0_pow2;
    end

    // The divider: 2^24 / d for d in (2^23, 2^24), 24 fraction bits.
    wire [24:0] quo;
    wire rem_nz;
    wire signed [11:0] ev;
    wire [4:0] fl;
    coray_rdiv #(.W(24), .EW(12), .K(K)) div (
        .clk(clk),
        .d(s1_d),
        .e(s1_e),
        .f({s1_sign, s1_nan, s1_inf, s1_zero, s1_pow2}),
        .quo(quo),
        .rem_nz(rem_nz),
        .e_out(ev),
        .f_out(fl)
    );
    wire sign = fl[4], nan = fl[3], inf = fl[2], zero = fl[1], pow2 = fl[0];

    // Stage: {leading 1, 23 fraction bits, guard, sticky} and the biased exponent; results
    // below the normal range shift right (by at most 2) into subnormal position.
    wire [25:0] n0 = pow2 ? 26'h2000000 : {quo, rem_nz};
    wire signed [11:0] e0 = pow2 ? ev + 12'sd1 : ev;
    wire [1:0] k = e0 == 0 ? 2'd1 : 2'd2;
    wire [27:0] den = {n0, 2'b0} >> k;
    reg [25:0] sd_n;
    reg [7:0] sd_e;
    reg sd_over, sd_sign, sd_nan, sd_inf, sd_zero, sd_flush;
    always @(posedge clk) begin
        if (e0 <= 0) begin
            sd_n <= {den[27:3], den[2] | den[1] | den[0]};
            sd_e <= 8'd0;
        end else begin
            sd_n <= n0;
            sd_e <= e0[7:0];
        end
        sd_over <= e0 >= 12'sd255;
        sd_flush <= FTZ && e0 <= 0;
        sd_sign <= sign;
        sd_nan <= nan;
        sd_inf <= inf;
        sd_zero <= zero;
    end

    // Stage: round to nearest even and pack.
    wire inc = sd_n[1] & (sd_n[0] | sd_n[2]);
    wire [30:0] pk = {sd_e, sd_n[24:2]} + {30'b0, inc};
    reg [31:0] sr_y;
    always @(posedge clk) begin
        if (sd_nan) sr_y <= 32'h7fc00000;
        else if (sd_zero || sd_over) sr_y <= {sd_sign, 8'hff, 23'b0};
        else if (sd_inf || sd_flush) sr_y <= {sd_sign, 31'b0};
        else sr_y <= {sd_sign, pk};
    end
    assign y = sr_y;
endmodule

// ---------------------------------------------------------------------------------------------
// The reduced-precision variant (CORAY_NARROW): F fraction bits (8 <= F <= 22), 8 exponent
// bits, flush to zero. A value is an f32 bit pattern whose low L = 23 - F bits are zero; the
// units read an operand's sign, exponent and top F fraction bits only (an operand's low bits are
// taken as zeros), treat exponent 0 as zero, and return results rounded to nearest, ties to
// even, at F bits, with the low L bits zero. A result whose magnitude after rounding is below
// 2^-126 becomes a zero of its sign; one at or above 2^128 an infinity. NaN results are
// 0x7FC00000. So every result equals the exact result rounded once to the narrow format
// (the testbenches check that against a model that rounds the exact double-precision value).

// y = x rounded from f32 to the narrow format (one cycle): the co-processor's inputs.
module coray_nround #(parameter F = 17) (input wire clk, input wire [31:0] a, output reg [31:0] y);
    localparam L = 23 - F;
    // Two cycles (`NR_LAT): the classes and the increment from the operand, registered; then
    // the increment's carry and the result. (In one cycle this was among the one-pipeline
    // core's last paths above 10 ns: the pipelines' operands arrive from across the device.)
    wire nan = a[30:23] == 8'hff && a[22:0] != 0;
    wire zero = a[30:23] == 0;
    wire sticky = L >= 2 ? |(a[22:0] & ~(23'h7fffff << (L - 1))) : 1'b0;
    wire inc = a[L-1] & (sticky | a[L]);
    reg [31:L] r_a;
    reg r_nan, r_zero, r_inc;
    always @(posedge clk) begin
        r_a <= a[31:L];
        r_nan <= nan;
        r_zero <= zero;
        r_inc <= inc;
    end
    // The carry of the increment runs into the exponent: the largest values round to infinity
    // (an infinity's fraction is zero, so it stays one).
    wire [30-L:0] pk = r_a[30:L] + {{(30 - L){1'b0}}, r_inc};
    always @(posedge clk) begin
        if (r_nan) y <= 32'h7fc00000;
        else if (r_zero) y <= {r_a[31], 31'b0};
        else y <= {r_a[31], pk, {L{1'b0}}};
    end
endmodule

// The narrow adder: 7 cycles (coray_fadd_core's stages, the first split in two).
module coray_nadd_core #(parameter F = 17) (
    input wire clk,
    input wire [31:0] a,
    input wire [31:0] b,
    output wire [31:0] y
);
    localparam L = 23 - F;
    localparam M = F + 1;          // significand bits
    // Stage 1a: the order by magnitude from the raw operands, beside both exponent differences
    // and the classes (the routed critical path was the zero test, the compare and the swap's
    // multiplexers in one cycle). An exponent-0 operand is a zero: it orders below every normal
    // one, and the order of two of them does not change the (zero) result.
    // (The classes themselves a stage later, from each operand's field tests registered here:
    // from the raw operands they were among the two-pipeline core's slower routed paths.)
    wire a_z = a[30:23] == 0, b_z = b[30:23] == 0;
    // The exponent differences from the raw fields, beside the zero tests (not after them:
    // the test, the exponent's multiplexer and the subtraction in a row were the two-pipeline
    // core's slowest pipeline path, 9.7 ns). The one used (larger minus smaller) is never
    // negative, and where an operand is a zero it is the smaller one, whose significand is 0:
    // its shift moves nothing and drops nothing, so its exponent field does not matter.
    wire [7:0] d_ab = a[30:23] - b[30:23], d_ba = b[30:23] - a[30:23];
    reg [31:L] r_a, r_b;
    reg r_az, r_bz, r_swap;
    reg [4:0] r_dab, r_dba;     // clamped to 31: beyond M + 2 everything is sticky anyway
    reg r_sub, r_a_ff, r_a_f0, r_b_ff, r_b_f0;
    always @(posedge clk) begin
        r_a <= a[31:L];
        r_b <= b[31:L];
        r_az <= a_z;
        r_bz <= b_z;
        r_a_ff <= &a[30:23];
        r_a_f0 <= a[22:L] == 0;
        r_b_ff <= &b[30:23];
        r_b_f0 <= b[22:L] == 0;
        r_swap <= b[30:L] > a[30:L];
        r_dab <= d_ab[7:5] != 0 ? 5'd31 : d_ab[4:0];
        r_dba <= d_ba[7:5] != 0 ? 5'd31 : d_ba[4:0];
        r_sub <= a[31] ^ b[31];
    end
    wire a_nan = r_a_ff && !r_a_f0, b_nan = r_b_ff && !r_b_f0;
    wire a_inf = r_a_ff && r_a_f0, b_inf = r_b_ff && r_b_f0;

    // Stage 1b: the larger operand x and the smaller z.
    // (A zero's significand is 0, whatever its fraction field holds.)
    wire [M-1:0] a_sig = r_az ? 0 : {1'b1, r_a[22:L]}, b_sig = r_bz ? 0 : {1'b1, r_b[22:L]};
    // The bits of z that the alignment drops below the round bit (bits 0 to d - 3), as a mask
    // made here, so that stage 2 finds the sticky bit beside the shift, not after it.
    wire [4:0] d1 = r_swap ? r_dba : r_dab;
    wire [M-1:0] drop = ~({M{1'b1}} << (d1 < 5'd2 ? 5'd0 : d1 - 5'd2));
    reg [M-1:0] s1_xm, s1_zm, s1_drop;
    reg [7:0] s1_xe;
    reg [4:0] s1_d;
    reg s1_sub, s1_sign, s1_nan, s1_inf, s1_inf_sign;
    always @(posedge clk) begin
        s1_drop <= drop;
        s1_xm <= r_swap ? b_sig : a_sig;
        s1_zm <= r_swap ? a_sig : b_sig;
        s1_xe <= r_swap ? (r_bz ? 8'd1 : r_b[30:23]) : (r_az ? 8'd1 : r_a[30:23]);
        s1_d <= d1;
        s1_sub <= r_sub;
        s1_sign <= r_swap ? r_b[31] : r_a[31];
        s1_nan <= a_nan || b_nan || (a_inf && b_inf && r_sub);
        s1_inf <= a_inf || b_inf;
        s1_inf_sign <= a_inf ? r_a[31] : r_b[31];
    end

    // Stage 2: align the smaller operand; guard, round and sticky bits below it.
    wire [M+1:0] zsh = {s1_zm, 2'b00} >> s1_d;
    reg [M+2:0] s2_xx, s2_zx;
    reg [7:0] s2_xe;
    reg s2_sub, s2_sign, s2_nan, s2_inf, s2_inf_sign;
    always @(posedge clk) begin
        s2_xx <= {s1_xm, 3'b000};
        s2_zx <= {zsh, |(s1_zm & s1_drop)};
        s2_xe <= s1_xe;
        s2_sub <= s1_sub;
        s2_sign <= s1_sign;
        s2_nan <= s1_nan;
        s2_inf <= s1_inf;
        s2_inf_sign <= s1_inf_sign;
    end

    // Stage 3: add or subtract (never negative: x has the larger magnitude).
    // Beside it, from the exponent alone: a mask of the sum's top xe bits (all from xe = M + 3
    // on). A sum without a carry leaves the normal range exactly when none of them is set.
    reg [M+3:0] s3_sum;
    reg [7:0] s3_xe;
    reg [M+2:0] s3_mask;
    reg s3_sub, s3_sign, s3_nan, s3_inf, s3_inf_sign;
    always @(posedge clk) begin
        s3_sum <= s2_sub ? {1'b0, s2_xx} - {1'b0, s2_zx} : {1'b0, s2_xx} + {1'b0, s2_zx};
        s3_xe <= s2_xe;
        s3_mask <= ~({(M + 3){1'b1}} >> s2_xe);
        s3_sub <= s2_sub;
        s3_sign <= s2_sign;
        s3_nan <= s2_nan;
        s3_inf <= s2_inf;
        s3_inf_sign <= s2_inf_sign;
    end

    // Stage 4a: how far to normalise left, and (beside the count, not after it) whether that
    // leaves the normal range: such a sum is exact, and flushed.
    wire [5:0] lz;
    coray_lzc #(.W(M + 3), .NW(6)) lzc (.x(s3_sum[M+2:0]), .n(lz));
    reg [M+3:0] s3b_sum;
    reg [7:0] s3b_xe;
    reg [5:0] s3b_sh;
    reg s3b_tiny, s3b_sub, s3b_sign, s3b_nan, s3b_inf, s3b_inf_sign;
    always @(posedge clk) begin
        s3b_sum <= s3_sum;
        s3b_xe <= s3_xe;
        s3b_sh <= lz;
        s3b_tiny <= !s3_sum[M+3] && (s3_sum[M+2:0] & s3_mask) == 0;
        s3b_sub <= s3_sub;
        s3b_sign <= s3_sign;
        s3b_nan <= s3_nan;
        s3b_inf <= s3_inf;
        s3b_inf_sign <= s3_inf_sign;
    end

    // Stage 4b: normalise (right by one on a carry, else left).
    wire [M+2:0] left = s3b_sum[M+2:0] << s3b_sh;
    reg [M+2:0] s4_n;
    reg [7:0] s4_e;
    reg s4_zero, s4_tiny, s4_sub, s4_sign, s4_nan, s4_inf, s4_inf_sign;
    always @(posedge clk) begin
        if (s3b_sum[M+3]) begin
            s4_n <= {s3b_sum[M+3:2], s3b_sum[1] | s3b_sum[0]};
            s4_e <= s3b_xe + 8'd1;
        end else begin
            s4_n <= left;
            s4_e <= s3b_xe - {2'b0, s3b_sh};
        end
        s4_zero <= s3b_sum == 0;
        s4_tiny <= s3b_tiny;
        s4_sub <= s3b_sub;
        s4_sign <= s3b_sign;
        s4_nan <= s3b_nan;
        s4_inf <= s3b_inf;
        s4_inf_sign <= s3b_inf_sign;
    end

    // Stage 5: round to nearest even and pack (the carry runs into the exponent).
    wire inc = s4_n[2] & (s4_n[1] | s4_n[0] | s4_n[3]);
    wire [30-L:0] pk = {s4_e, s4_n[M+1:3]} + {{(30 - L){1'b0}}, inc};
    reg [31:0] s5_y;
    always @(posedge clk) begin
        if (s4_nan) s5_y <= 32'h7fc00000;
        else if (s4_inf) s5_y <= {s4_inf_sign, 8'hff, 23'b0};
        else if (s4_zero) s5_y <= {s4_sign & ~s4_sub, 31'b0};
        else if (s4_tiny) s5_y <= {s4_sign, 31'b0};
        else if (s4_e == 8'hff) s5_y <= {s4_sign, 8'hff, 23'b0};
        else s5_y <= {s4_sign, pk, {L{1'b0}}};
    end
    assign y = s5_y;
endmodule

// The narrow multiplier: 4 cycles. The M x M significand product (M = F + 1 <= 18) is one
// 18 x 18 DSP block, between registers of its own.
module coray_nmul_core #(parameter F = 17) (
    input wire clk,
    input wire [31:0] a,
    input wire [31:0] b,
    output wire [31:0] y
);
    localparam L = 23 - F;
    localparam M = F + 1;
    // Stage 1: unpack, the exponent sum (biased, for a product in [1, 2)), and each operand's
    // field tests (exponent all ones, exponent zero, fraction zero) as flip-flops; stage 2
    // combines them into the classes. (The classes from the raw operands in one cycle were
    // among the two-pipeline core's slowest routed paths, 10.0 to 10.4 ns.)
    reg [M-1:0] s1_am, s1_bm;
    reg signed [10:0] s1_e;
    reg s1_sign, s1_a_ff, s1_a_z, s1_a_f0, s1_b_ff, s1_b_z, s1_b_f0;
    always @(posedge clk) begin
        s1_am <= {1'b1, a[22:L]};
        s1_bm <= {1'b1, b[22:L]};
        s1_e <= $signed({3'b0, a[30:23]}) + $signed({3'b0, b[30:23]}) - 11'sd127;
        s1_sign <= a[31] ^ b[31];
        s1_a_ff <= &a[30:23];
        s1_a_z <= a[30:23] == 0;
        s1_a_f0 <= a[22:L] == 0;
        s1_b_ff <= &b[30:23];
        s1_b_z <= b[30:23] == 0;
        s1_b_f0 <= b[22:L] == 0;
    end
    wire a_nan = s1_a_ff && !s1_a_f0, b_nan = s1_b_ff && !s1_b_f0;
    wire a_inf = s1_a_ff && s1_a_f0, b_inf = s1_b_ff && s1_b_f0;

    // Stage 2: the product. In synthesis for the ECP5 (M <= 18) the DSP block is instantiated
    // with its own operand and product registers (REG_INPUTA/B, REG_OUTPUT: stage 1's
    // significands and s2_p), so that no route runs through the block's multiplier between
    // flip-flops in the fabric: with Yosys's combinational block those were the two-pipeline
    // core's slowest paths (11.4 ns). rtl/test.sh checks this instance against
    // rtl/tb/mult18x18d.v, a model of the block in that mode.
    wire [2*M-1:0] s2_p;
    reg signed [10:0] s2_e;
    reg s2_sign, s2_nan, s2_inf, s2_zero;
    // The block instance in synthesis only (Yosys defines SYNTHESIS), where the significand
    // fits its 18-bit operands; the behavioural product otherwise.
`ifdef SYNTHESIS
    localparam DSP = M <= 18;
`else
    localparam DSP = 0;
`endif
    generate
        if (DSP) begin : g_dsp
            wire [17:0] dsp_a = {{(18 - M){1'b0}}, 1'b1, a[22:L]};
            wire [17:0] dsp_b = {{(18 - M){1'b0}}, 1'b1, b[22:L]};
            wire [35:0] dsp_p;
            MULT18X18D #(
                .REG_INPUTA_CLK("CLK0"), .REG_INPUTB_CLK("CLK0"), .REG_OUTPUT_CLK("CLK0"),
                .REG_PIPELINE_CLK("NONE"), .REG_INPUTC_CLK("NONE"), .GSR("DISABLED"),
                .RESETMODE("SYNC"), .SOURCEB_MODE("B_SHIFT"), .MULT_BYPASS("DISABLED")
            ) u_dsp (
                .CLK0(clk), .CE0(1'b1), .RST0(1'b0),
                .SIGNEDA(1'b0), .SIGNEDB(1'b0), .SOURCEA(1'b0), .SOURCEB(1'b0),
                .A0(dsp_a[0]), .B0(dsp_b[0]),
                .A1(dsp_a[1]), .B1(dsp_b[1]),
                .A2(dsp_a[2]), .B2(dsp_b[2]),
                .A3(dsp_a[3]), .B3(dsp_b[3]),
                .A4(dsp_a[4]), .B4(dsp_b[4]),
                .A5(dsp_a[5]), .B5(dsp_b[5]),
                .A6(dsp_a[6]), .B6(dsp_b[6]),
                .A7(dsp_a[7]), .B7(dsp_b[7]),
                .A8(dsp_a[8]), .B8(dsp_b[8]),
                .A9(dsp_a[9]), .B9(dsp_b[9]),
                .A10(dsp_a[10]), .B10(dsp_b[10]),
                .A11(dsp_a[11]), .B11(dsp_b[11]),
                .A12(dsp_a[12]), .B12(dsp_b[12]),
                .A13(dsp_a[13]), .B13(dsp_b[13]),
                .A14(dsp_a[14]), .B14(dsp_b[14]),
                .A15(dsp_a[15]), .B15(dsp_b[15]),
                .A16(dsp_a[16]), .B16(dsp_b[16]),
                .A17(dsp_a[17]), .B17(dsp_b[17]),
                .P0(dsp_p[0]), .P1(dsp_p[1]),
                .P2(dsp_p[2]), .P3(dsp_p[3]),
                .P4(dsp_p[4]), .P5(dsp_p[5]),
                .P6(dsp_p[6]), .P7(dsp_p[7]),
                .P8(dsp_p[8]), .P9(dsp_p[9]),
                .P10(dsp_p[10]), .P11(dsp_p[11]),
                .P12(dsp_p[12]), .P13(dsp_p[13]),
                .P14(dsp_p[14]), .P15(dsp_p[15]),
                .P16(dsp_p[16]), .P17(dsp_p[17]),
                .P18(dsp_p[18]), .P19(dsp_p[19]),
                .P20(dsp_p[20]), .P21(dsp_p[21]),
                .P22(dsp_p[22]), .P23(dsp_p[23]),
                .P24(dsp_p[24]), .P25(dsp_p[25]),
                .P26(dsp_p[26]), .P27(dsp_p[27]),
                .P28(dsp_p[28]), .P29(dsp_p[29]),
                .P30(dsp_p[30]), .P31(dsp_p[31]),
                .P32(dsp_p[32]), .P33(dsp_p[33]),
                .P34(dsp_p[34]), .P35(dsp_p[35])
            );
            assign s2_p = dsp_p[2*M-1:0];
        end else begin : g_mul
            reg [2*M-1:0] p_r;
            always @(posedge clk) p_r <= s1_am * s1_bm;
            assign s2_p = p_r;
        end
    endgenerate
    always @(posedge clk) begin
        s2_e <= s1_e;
        s2_sign <= s1_sign;
        s2_nan <= a_nan || b_nan || (a_inf && s1_b_z) || (b_inf && s1_a_z);
        s2_inf <= a_inf || b_inf;
        s2_zero <= s1_a_z || s1_b_z;
    end

    // Stage 3: normalise (the product of two significands in [1, 2) is in [1, 4)); the guard
    // and sticky bits.
    wire hi = s2_p[2*M-1];
    reg [M-1:0] s3_m;
    reg s3_g, s3_st;
    reg signed [10:0] s3_e;
    reg s3_sign, s3_nan, s3_inf, s3_zero;
    always @(posedge clk) begin
        s3_m <= hi ? s2_p[2*M-1:M] : s2_p[2*M-2:M-1];
        s3_g <= hi ? s2_p[M-1] : s2_p[M-2];
        s3_st <= hi ? |s2_p[M-2:0] : |s2_p[M-3:0];
        s3_e <= s2_e + (hi ? 11'sd1 : 11'sd0);
        s3_sign <= s2_sign;
        s3_nan <= s2_nan;
        s3_inf <= s2_inf;
        s3_zero <= s2_zero;
    end

    // Stage 4: round to nearest even and pack. Below the normal range the result is flushed,
    // unless rounding carries it up to the smallest normal (tininess after rounding).
    wire inc = s3_g & (s3_st | s3_m[0]);
    wire [30-L:0] pk = {s3_e[7:0], s3_m[M-2:0]} + {{(30 - L){1'b0}}, inc};
    reg [31:0] s4_y;
    always @(posedge clk) begin
        if (s3_nan) s4_y <= 32'h7fc00000;
        else if (s3_inf || s3_e >= 11'sd255) s4_y <= {s3_sign, 8'hff, 23'b0};
        else if (s3_zero) s4_y <= {s3_sign, 31'b0};
        else if (s3_e <= 11'sd0)
            s4_y <= {s3_sign, s3_e == 11'sd0 && (&s3_m) && inc ? 8'd1 : 8'd0, 23'b0};
        else s4_y <= {s3_sign, pk, {L{1'b0}}};
    end
    assign y = s4_y;
endmodule

// The narrow reciprocal: 3 + M / RCP_PER_STAGE cycles; a restoring divider as coray_frcp_core's,
// with no subnormals to normalise.
module coray_nrcp_core #(parameter F = 17) (
    input wire clk,
    input wire [31:0] a,
    output wire [31:0] y
);
    localparam L = 23 - F;
    localparam M = F + 1;
    localparam K = `RCP_PER_STAGE;

    // Stage 1: unpack and the field tests; the biased exponent of 1/a (253 - e, one more for a
    // power of two, whose reciprocal is exact). The field tests travel through the divider and
    // make the classes after it (NaN: exponent all ones and a fraction; infinity: all ones and
    // none), so that no cycle runs from the operand through the whole classification (among
    // the two-pipeline core's slower routed paths).
    reg [M-1:0] s0_d;
    reg signed [10:0] s0_e;
    reg s0_sign, s0_ff, s0_zero, s0_pow2;
    always @(posedge clk) begin
        s0_d <= {1'b1, a[22:L]};
        s0_e <= 11'sd253 - $signed({3'b0, a[30:23]});
        s0_sign <= a[31];
        s0_ff <= &a[30:23];
        s0_zero <= a[30:23] == 0;
        s0_pow2 <= a[22:L] == 0;
    end

    // The divider: 2^M / d for d in (2^(M-1), 2^M), M fraction bits (F kept and a guard bit).
    wire [M:0] quo;
    wire rem_nz;
    wire signed [10:0] ev;
    wire [4:0] fl;
    coray_rdiv #(.W(M), .EW(11), .K(K)) div (
        .clk(clk),
        .d(s0_d),
        .e(s0_e),
        .f({s0_sign, s0_ff, 1'b0, s0_zero, s0_pow2}),
        .quo(quo),
        .rem_nz(rem_nz),
        .e_out(ev),
        .f_out(fl)
    );
    wire sign = fl[4], nan = fl[3] && !fl[0], inf = fl[3] && fl[0], zero = fl[1], pow2 = fl[0];

    // Stage: {leading 1, F fraction bits, guard, sticky} and the exponent. A quotient never
    // rounds up to 2 (2 - 2^M / d > 2^-M for every d in (2^(M-1), 2^M)), so a result below the
    // normal range before rounding stays below it: flushed.
    reg [M+1:0] sd_n;
    reg [7:0] sd_e;
    reg sd_sign, sd_nan, sd_inf, sd_zero, sd_flush;
    always @(posedge clk) begin
        sd_n <= pow2 ? {1'b1, {(M + 1){1'b0}}} : {quo, rem_nz};
        sd_e <= pow2 ? ev[7:0] + 8'd1 : ev[7:0];
        sd_flush <= pow2 ? ev < 11'sd0 : ev <= 11'sd0;
        sd_sign <= sign;
        sd_nan <= nan;
        sd_inf <= inf;
        sd_zero <= zero;
    end

    // Stage: round to nearest even and pack.
    wire inc = sd_n[1] & (sd_n[0] | sd_n[2]);
    wire [30-L:0] pk = {sd_e, sd_n[M:2]} + {{(30 - L){1'b0}}, inc};
    reg [31:0] sr_y;
    always @(posedge clk) begin
        if (sd_nan) sr_y <= 32'h7fc00000;
        else if (sd_zero) sr_y <= {sd_sign, 8'hff, 23'b0};
        else if (sd_inf || sd_flush) sr_y <= {sd_sign, 31'b0};
        else sr_y <= {sd_sign, pk, {L{1'b0}}};
    end
    assign y = sr_y;
endmodule

// The reciprocals' restoring divider: 2^W / d for d in (2^(W-1), 2^W). The integer bit is 1
// (remainder 2^W - d), then W fraction bits, one per step, with a register every K steps; an
// exponent e and flags f travel alongside. Latency W / K cycles.
module coray_rdiv #(
    parameter W = 24,
    parameter EW = 12,
    parameter FW = 5,
    parameter K = 1
) (
    input wire clk,
    input wire [W-1:0] d,
    input wire [EW-1:0] e,
    input wire [FW-1:0] f,
    output wire [W:0] quo,
    output wire rem_nz,         // the remainder is not zero (the sticky bit)
    output wire [EW-1:0] e_out,
    output wire [FW-1:0] f_out
);
    wire [W:0] rem [0:W] /*verilator split_var*/;
    wire [W:0] qv [0:W] /*verilator split_var*/;
    wire [W-1:0] dv [0:W] /*verilator split_var*/;
    wire [EW-1:0] ev [0:W] /*verilator split_var*/;
    wire [FW-1:0] fl [0:W] /*verilator split_var*/;
    assign rem[0] = {1'b1, {W{1'b0}}} - {1'b0, d};
    assign qv[0] = {{W{1'b0}}, 1'b1};
    assign dv[0] = d;
    assign ev[0] = e;
    assign fl[0] = f;
    genvar i;
    generate
        for (i = 0; i < W; i = i + 1) begin : step
            wire [W+1:0] r2 = {rem[i], 1'b0};
            wire ge = r2 >= {2'b0, dv[i]};
            wire [W+1:0] diff = r2 - {2'b0, dv[i]};
            wire [W:0] rn = ge ? diff[W:0] : r2[W:0];
            wire [W:0] qn = {qv[i][W-1:0], ge};
            if ((i + 1) % K == 0) begin : reg_stage
                reg [W:0] r_rem, r_quo;
                reg [W-1:0] r_dv;
                reg [EW-1:0] r_ev;
                reg [FW-1:0] r_fl;
                always @(posedge clk) begin
                    r_rem <= rn;
                    r_quo <= qn;
                    r_dv <= dv[i];
                    r_ev <= ev[i];
                    r_fl <= fl[i];
                end
                assign rem[i+1] = r_rem;
                assign qv[i+1] = r_quo;
                assign dv[i+1] = r_dv;
                assign ev[i+1] = r_ev;
                assign fl[i+1] = r_fl;
            end else begin : comb_stage
                assign rem[i+1] = rn;
                assign qv[i+1] = qn;
                assign dv[i+1] = dv[i];
                assign ev[i+1] = ev[i];
                assign fl[i+1] = fl[i];
            end
        end
    endgenerate
    assign quo = qv[W];
    assign rem_nz = rem[W] != 0;
    assign e_out = ev[W];
    assign f_out = fl[W];
endmodule

// a <= b in IEEE order (false when either is NaN; -0 == +0). Combinational.
module coray_fle (
    input wire [31:0] a,
    input wire [31:0] b,
    output wire le
);
    // FTZ: subnormal operands compare as zeros.
    wire [31:0] ai = `CORAY_FTZ_BIT && a[30:23] == 0 ? {a[31], 31'b0} : a;
    wire [31:0] bi = `CORAY_FTZ_BIT && b[30:23] == 0 ? {b[31], 31'b0} : b;
    wire nan = (ai[30:23] == 8'hff && ai[22:0] != 0) || (bi[30:23] == 8'hff && bi[22:0] != 0);
    wire zeros = ai[30:0] == 0 && bi[30:0] == 0;
    reg r;
    always @(*) begin
        case ({ai[31], bi[31]})
            2'b00: r = ai[30:0] <= bi[30:0];
            2'b11: r = ai[30:0] >= bi[30:0];
            2'b10: r = 1'b1;
            default: r = zeros;
        endcase
    end
    assign le = !nan && r;
endmodule

// coray_fle with its terms registered: `le` is a <= b for the operands of one cycle earlier,
// from registered magnitude compares, zero and NaN tests and signs (one level of logic after
// them), so that a carry chain and the decision are not one cycle.
module coray_fle_reg (
    input wire clk,
    input wire [31:0] a,
    input wire [31:0] b,
    output wire le
);
    // A zero (FTZ: also a subnormal, which counts as one).
    wire az = `CORAY_FTZ_BIT ? a[30:23] == 0 : a[30:0] == 0;
    wire bz = `CORAY_FTZ_BIT ? b[30:23] == 0 : b[30:0] == 0;
    reg r_az, r_bz, r_nan, r_sa, r_sb, r_le, r_ge;
    always @(posedge clk) begin
        r_az <= az;
        r_bz <= bz;
        r_nan <= (a[30:23] == 8'hff && a[22:0] != 0) || (b[30:23] == 8'hff && b[22:0] != 0);
        r_sa <= a[31];
        r_sb <= b[31];
        r_le <= a[30:0] <= b[30:0];
        r_ge <= a[30:0] >= b[30:0];
    end
    reg r;
    always @(*) begin
        case ({r_sa, r_sb})
            2'b00: r = r_az || (!r_bz && r_le);
            2'b11: r = r_bz || (!r_az && r_ge);
            2'b10: r = 1'b1;
            default: r = r_az && r_bz;
        endcase
    end
    assign le = !r_nan && r;
endmodule

// D-cycle delay line (D = 0: a wire).
module coray_delay #(
    parameter W = 1,
    parameter D = 1
) (
    input wire clk,
    input wire [W-1:0] d,
    output wire [W-1:0] q
);
    generate
        if (D == 0) begin : wire_only
            assign q = d;
        end else if (D == 1) begin : one
            reg [W-1:0] r;
            always @(posedge clk) r <= d;
            assign q = r;
        end else if (D < 4 || W < 16) begin : regs
            reg [W*D-1:0] r;
            always @(posedge clk) r <= {r[W*(D-1)-1:0], d};
            assign q = r[W*D-1-:W];
        end else begin : ram
            // Long, wide delays as a ring buffer in RAM (block or LUT RAM, as the synthesiser
            // picks) instead of W * D flip-flops: the input registered (d_r: placed beside the
            // RAM, so that the route from wherever d is made ends in a flip-flop; into the LUT
            // RAMs' write data it was among the two-pipeline core's slowest routed paths),
            // then a ring of L = D - 2 entries written at p and read at p + 1 (the entry
            // written L - 1 cycles earlier) into the read register r, then one more register,
            // so that the RAM's slow clock-to-output (5.8 ns for a block RAM on the ECP5 at
            // speed 6, the routed critical path once) drives only a flip-flop, never logic.
            localparam L = D - 2;
            localparam PW = $clog2(L);
            reg [W-1:0] mem[0:L-1];
            reg [PW-1:0] p = 0;
            reg [W-1:0] d_r, r, r2;
            /* verilator lint_off WIDTH */
            wire [PW-1:0] pn = p == L - 1 ? {PW{1'b0}} : p + 1'b1;
            /* verilator lint_on WIDTH */
            always @(posedge clk) begin
                d_r <= d;
                mem[p] <= d_r;
                r <= mem[pn];
                r2 <= r;
                p <= pn;
            end
            assign q = r2;
        end
    endgenerate
endmodule

// A register as an instance of its own, so that no synthesis pass merges it with an equal one
// elsewhere (coray_fmul's DSP operand copies).
(* keep_hierarchy *)
module coray_kreg #(parameter W = 1) (input wire clk, input wire [W-1:0] d, output reg [W-1:0] q);
    always @(posedge clk) q <= d;
endmodule

`default_nettype wire
