// One Moller-Trumbore pipeline: accepts one ray-triangle pair per cycle and answers `MT_LAT
// cycles later with the hit flag and t, u, v. It performs exactly the IEEE single-precision
// operations of coray_geom::intersect_triangle, in the same order (27 multiplications, 20
// additions, one true division as a reciprocal of the determinant), so its answers equal the
// host's bit for bit:
//   e1 = v1 - v0, e2 = v2 - v0, s = o - v0
//   p = d x e2, q = s x e1                       (x: y*z' - z*y', z*x' - x*z', x*y' - y*x')
//   det = e1 . p, inv = 1 / det                  (a . b = (ax*bx + ay*by) + az*bz)
//   u = (s . p) * inv, v = (d . q) * inv, t = (e2 . q) * inv
//   hit = det != 0, det finite, -eps <= u <= 1 + eps, v >= -eps, u + v <= 1 + eps,
//         tmin <= t <= tmax
// Rays are {tmax, tmin, dz, dy, dx, oz, oy, ox} (ox in the low word), triangles
// {v2z, ..., v0y, v0x} (v0x in the low word), as they lie in the wire protocol's buffers.
`include "coray_defs.vh"
`default_nettype none

module coray_mt #(
    parameter TAGW = 16,
    // How many of the 27 multipliers build their mantissa product from three DSP blocks
    // instead of two (fewer LUTs; see coray_fmul); the rest use two.
    parameter MUL3 = 0
) (
    input wire clk,
    input wire in_valid,
    input wire [TAGW-1:0] in_tag,
    input wire [255:0] ray,
    input wire [287:0] tria,
    output wire out_valid,
    output wire [TAGW-1:0] out_tag,
    output reg out_hit,
    output reg [31:0] out_t,
    output reg [31:0] out_u,
    output reg [31:0] out_v
);
    localparam LA = `FADD_LAT;
    localparam LM = `FMUL_LAT;
    localparam LR = `FRCP_LAT;

    // The reduced-precision variant (CORAY_NARROW) first rounds the ray's origin and direction
    // and the triangle's corners to its format (`NR_LAT cycles); the interval stays f32.
    wire [255:0] ray_n;
    wire [287:0] tria_n;
`ifdef CORAY_NARROW
    genvar g;
    generate
        for (g = 0; g < 6; g = g + 1) begin : nr_ray
            coray_nround #(.F(`CORAY_FRAC)) u (.clk(clk), .a(ray[32*g+:32]), .y(ray_n[32*g+:32]));
        end
        for (g = 0; g < 9; g = g + 1) begin : nr_tri
            coray_nround #(.F(`CORAY_FRAC)) u (.clk(clk), .a(tria[32*g+:32]), .y(tria_n[32*g+:32]));
        end
    endgenerate
    coray_delay #(.W(64), .D(`NR_LAT)) dl_nr_iv (.clk(clk), .d(ray[255:192]), .q(ray_n[255:192]));
`else
    assign ray_n = ray;
    assign tria_n = tria;
`endif
    wire [31:0] ox = ray_n[31:0], oy = ray_n[63:32], oz = ray_n[95:64];
    wire [31:0] dx = ray_n[127:96], dy = ray_n[159:128], dz = ray_n[191:160];
    wire [31:0] tmin = ray_n[223:192], tmax = ray_n[255:224];
    wire [31:0] ax = tria_n[31:0], ay = tria_n[63:32], az = tria_n[95:64];
    wire [31:0] bx = tria_n[127:96], by = tria_n[159:128], bz = tria_n[191:160];
    wire [31:0] cx = tria_n[223:192], cy = tria_n[255:224], cz = tria_n[287:256];
    localparam [31:0] SIGN = 32'h80000000;

    // Level 1 (adders): edges and the origin relative to v0. a - b is a + (-b), exactly.
    wire [31:0] e1x, e1y, e1z, e2x, e2y, e2z, sx, sy, sz;
    coray_fadd a_e1x (.clk(clk), .a(bx), .b(ax ^ SIGN), .y(e1x));
    coray_fadd a_e1y (.clk(clk), .a(by), .b(ay ^ SIGN), .y(e1y));
    coray_fadd a_e1z (.clk(clk), .a(bz), .b(az ^ SIGN), .y(e1z));
    coray_fadd a_e2x (.clk(clk), .a(cx), .b(ax ^ SIGN), .y(e2x));
    coray_fadd a_e2y (.clk(clk), .a(cy), .b(ay ^ SIGN), .y(e2y));
    coray_fadd a_e2z (.clk(clk), .a(cz), .b(az ^ SIGN), .y(e2z));
    coray_fadd a_sx (.clk(clk), .a(ox), .b(ax ^ SIGN), .y(sx));
    coray_fadd a_sy (.clk(clk), .a(oy), .b(ay ^ SIGN), .y(sy));
    coray_fadd a_sz (.clk(clk), .a(oz), .b(az ^ SIGN), .y(sz));
    wire [95:0] d1;  // the direction, level with the edges
    coray_delay #(.W(96), .D(LA)) dl_d1 (.clk(clk), .d({dz, dy, dx}), .q(d1));
    wire [31:0] d1x = d1[31:0], d1y = d1[63:32], d1z = d1[95:64];

    // Level 2 (multipliers): the cross products' terms.
    wire [31:0] p0a, p0b, p1a, p1b, p2a, p2b, q0a, q0b, q1a, q1b, q2a, q2b;
    coray_fmul #(.DSPS(0 < MUL3 ? 3 : 2)) m_p0a (.clk(clk), .a(d1y), .b(e2z), .y(p0a));
    coray_fmul #(.DSPS(1 < MUL3 ? 3 : 2)) m_p0b (.clk(clk), .a(d1z), .b(e2y), .y(p0b));
    coray_fmul #(.DSPS(2 < MUL3 ? 3 : 2)) m_p1a (.clk(clk), .a(d1z), .b(e2x), .y(p1a));
    coray_fmul #(.DSPS(3 < MUL3 ? 3 : 2)) m_p1b (.clk(clk), .a(d1x), .b(e2z), .y(p1b));
    coray_fmul #(.DSPS(4 < MUL3 ? 3 : 2)) m_p2a (.clk(clk), .a(d1x), .b(e2y), .y(p2a));
    coray_fmul #(.DSPS(5 < MUL3 ? 3 : 2)) m_p2b (.clk(clk), .a(d1y), .b(e2x), .y(p2b));
    coray_fmul #(.DSPS(6 < MUL3 ? 3 : 2)) m_q0a (.clk(clk), .a(sy), .b(e1z), .y(q0a));
    coray_fmul #(.DSPS(7 < MUL3 ? 3 : 2)) m_q0b (.clk(clk), .a(sz), .b(e1y), .y(q0b));
    coray_fmul #(.DSPS(8 < MUL3 ? 3 : 2)) m_q1a (.clk(clk), .a(sz), .b(e1x), .y(q1a));
    coray_fmul #(.DSPS(9 < MUL3 ? 3 : 2)) m_q1b (.clk(clk), .a(sx), .b(e1z), .y(q1b));
    coray_fmul #(.DSPS(10 < MUL3 ? 3 : 2)) m_q2a (.clk(clk), .a(sx), .b(e1y), .y(q2a));
    coray_fmul #(.DSPS(11 < MUL3 ? 3 : 2)) m_q2b (.clk(clk), .a(sy), .b(e1x), .y(q2b));

    // Level 3 (adders): p and q. The vectors needed later wait LM + LA cycles.
    wire [31:0] px, py, pz, qx, qy, qz;
    coray_fadd a_px (.clk(clk), .a(p0a), .b(p0b ^ SIGN), .y(px));
    coray_fadd a_py (.clk(clk), .a(p1a), .b(p1b ^ SIGN), .y(py));
    coray_fadd a_pz (.clk(clk), .a(p2a), .b(p2b ^ SIGN), .y(pz));
    coray_fadd a_qx (.clk(clk), .a(q0a), .b(q0b ^ SIGN), .y(qx));
    coray_fadd a_qy (.clk(clk), .a(q1a), .b(q1b ^ SIGN), .y(qy));
    coray_fadd a_qz (.clk(clk), .a(q2a), .b(q2b ^ SIGN), .y(qz));
    wire [383:0] v3;
    coray_delay #(.W(384), .D(LM + LA)) dl_v3 (
        .clk(clk),
        .d({d1, sz, sy, sx, e2z, e2y, e2x, e1z, e1y, e1x}),
        .q(v3)
    );
    wire [31:0] e1x3 = v3[31:0], e1y3 = v3[63:32], e1z3 = v3[95:64];
    wire [31:0] e2x3 = v3[127:96], e2y3 = v3[159:128], e2z3 = v3[191:160];
    wire [31:0] sx3 = v3[223:192], sy3 = v3[255:224], sz3 = v3[287:256];
    wire [31:0] dx3 = v3[319:288], dy3 = v3[351:320], dz3 = v3[383:352];

    // Level 4 (multipliers): the four dot products' terms.
    wire [31:0] det0, det1, det2, u0, u1, u2, v0, v1, v2, t0, t1, t2;
    coray_fmul #(.DSPS(12 < MUL3 ? 3 : 2)) m_det0 (.clk(clk), .a(e1x3), .b(px), .y(det0));
    coray_fmul #(.DSPS(13 < MUL3 ? 3 : 2)) m_det1 (.clk(clk), .a(e1y3), .b(py), .y(det1));
    coray_fmul #(.DSPS(14 < MUL3 ? 3 : 2)) m_det2 (.clk(clk), .a(e1z3), .b(pz), .y(det2));
    coray_fmul #(.DSPS(15 < MUL3 ? 3 : 2)) m_u0 (.clk(clk), .a(sx3), .b(px), .y(u0));
    coray_fmul #(.DSPS(16 < MUL3 ? 3 : 2)) m_u1 (.clk(clk), .a(sy3), .b(py), .y(u1));
    coray_fmul #(.DSPS(17 < MUL3 ? 3 : 2)) m_u2 (.clk(clk), .a(sz3), .b(pz), .y(u2));
    coray_fmul #(.DSPS(18 < MUL3 ? 3 : 2)) m_v0 (.clk(clk), .a(dx3), .b(qx), .y(v0));
    coray_fmul #(.DSPS(19 < MUL3 ? 3 : 2)) m_v1 (.clk(clk), .a(dy3), .b(qy), .y(v1));
    coray_fmul #(.DSPS(20 < MUL3 ? 3 : 2)) m_v2 (.clk(clk), .a(dz3), .b(qz), .y(v2));
    coray_fmul #(.DSPS(21 < MUL3 ? 3 : 2)) m_t0 (.clk(clk), .a(e2x3), .b(qx), .y(t0));
    coray_fmul #(.DSPS(22 < MUL3 ? 3 : 2)) m_t1 (.clk(clk), .a(e2y3), .b(qy), .y(t1));
    coray_fmul #(.DSPS(23 < MUL3 ? 3 : 2)) m_t2 (.clk(clk), .a(e2z3), .b(qz), .y(t2));

    // Levels 5 and 6 (adders): (x + y) + z.
    wire [31:0] det01, u01, v01, t01, det, un, vn, tn;
    coray_fadd a_det01 (.clk(clk), .a(det0), .b(det1), .y(det01));
    coray_fadd a_u01 (.clk(clk), .a(u0), .b(u1), .y(u01));
    coray_fadd a_v01 (.clk(clk), .a(v0), .b(v1), .y(v01));
    coray_fadd a_t01 (.clk(clk), .a(t0), .b(t1), .y(t01));
    wire [127:0] z5;
    coray_delay #(.W(128), .D(LA)) dl_z5 (.clk(clk), .d({t2, v2, u2, det2}), .q(z5));
    coray_fadd a_det (.clk(clk), .a(det01), .b(z5[31:0]), .y(det));
    coray_fadd a_un (.clk(clk), .a(u01), .b(z5[63:32]), .y(un));
    coray_fadd a_vn (.clk(clk), .a(v01), .b(z5[95:64]), .y(vn));
    coray_fadd a_tn (.clk(clk), .a(t01), .b(z5[127:96]), .y(tn));

    // Level 7: the reciprocal; the determinant's test and the numerators wait for it.
    wire [31:0] inv;
    coray_frcp r_inv (.clk(clk), .a(det), .y(inv));
    wire det_ok = det[30:0] != 0 && det[30:23] != 8'hff;
    wire [96:0] n7;
    coray_delay #(.W(97), .D(LR)) dl_n7 (.clk(clk), .d({det_ok, tn, vn, un}), .q(n7));

    // Level 8 (multipliers): u, v, t.
    wire [31:0] u, v, t;
    coray_fmul #(.DSPS(24 < MUL3 ? 3 : 2)) m_u (.clk(clk), .a(n7[31:0]), .b(inv), .y(u));
    coray_fmul #(.DSPS(25 < MUL3 ? 3 : 2)) m_v (.clk(clk), .a(n7[63:32]), .b(inv), .y(v));
    coray_fmul #(.DSPS(26 < MUL3 ? 3 : 2)) m_t (.clk(clk), .a(n7[95:64]), .b(inv), .y(t));
    wire det_ok8;
    coray_delay #(.W(1), .D(LM)) dl_ok8 (.clk(clk), .d(n7[96]), .q(det_ok8));
    // The ray interval, level with t.
    localparam LT = 4 * LA + 3 * LM + LR;
    wire [63:0] iv;
    coray_delay #(.W(64), .D(LT)) dl_iv (.clk(clk), .d({tmax, tmin}), .q(iv));

    // Level 9 (adder): u + v; everything else is compared now and waits.
    wire [31:0] uv;
    coray_fadd a_uv (.clk(clk), .a(u), .b(v), .y(uv));
    // The compares in two steps (coray_fle_reg: their terms registered, then combined into c9),
    // then their AND a cycle later: the compares and the AND in one cycle, into the delay line's
    // RAM, were a routed critical path once, and the compares alone into c9 later (the narrow
    // pipeline alone at 89 MHz). All within the adder's latency.
    wire u_lo, u_hi, v_lo, t_lo, t_hi;
    coray_fle_reg c_u_lo (.clk(clk), .a(`F32_NEG_EDGE_EPS), .b(u), .le(u_lo));
    coray_fle_reg c_u_hi (.clk(clk), .a(u), .b(`F32_ONE_EDGE_EPS), .le(u_hi));
    coray_fle_reg c_v_lo (.clk(clk), .a(`F32_NEG_EDGE_EPS), .b(v), .le(v_lo));
    coray_fle_reg c_t_lo (.clk(clk), .a(iv[31:0]), .b(t), .le(t_lo));
    coray_fle_reg c_t_hi (.clk(clk), .a(t), .b(iv[63:32]), .le(t_hi));
    reg ok9a;
    reg [5:0] c9;
    reg [95:0] r9a, r9;
    always @(posedge clk) begin
        ok9a <= det_ok8;
        r9a <= {t, v, u};
        c9 <= {ok9a, u_lo, u_hi, v_lo, t_lo, t_hi};
        r9 <= r9a;
    end
    wire [96:0] w9;
    coray_delay #(.W(97), .D(LA - 2)) dl_w9 (
        .clk(clk),
        .d({&c9, r9}),
        .q(w9)
    );
    // u + v <= 1 + eps the same way: its terms registered beside the rest, one cycle more.
    wire uv_ok;
    coray_fle_reg c_uv (.clk(clk), .a(uv), .b(`F32_ONE_EDGE_EPS), .le(uv_ok));
    reg [96:0] w9b;
    always @(posedge clk) w9b <= w9;

    always @(posedge clk) begin
        out_hit <= w9b[96] && uv_ok;
        out_u <= w9b[31:0];
        out_v <= w9b[63:32];
        out_t <= w9b[95:64];
    end

    // Valid and tag travel alongside.
    coray_delay #(.W(TAGW + 1), .D(`MT_LAT)) dl_tag (
        .clk(clk),
        .d({in_valid, in_tag}),
        .q({out_valid, out_tag})
    );
endmodule

`default_nettype wire
