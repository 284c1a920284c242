// Shared constants of the coray co-processor RTL: unit latencies (cycles from operands to
// result, one operation accepted per cycle) and the wire protocol's fields.
`ifndef CORAY_DEFS_VH
`define CORAY_DEFS_VH

// CORAY_NARROW (defined on the command line) selects the reduced-precision variant: every
// operation rounds to CORAY_FRAC fraction bits (default 17: an 18-bit significand, one 18 x 18
// DSP block per product), values travel as f32 bit patterns whose low 23 - CORAY_FRAC bits are
// zero, and subnormals are flushed (it implies CORAY_FTZ). docs/fpga.md, "Reduced precision".
`ifdef CORAY_NARROW
`ifndef CORAY_FRAC
`define CORAY_FRAC 17
`endif
`ifndef CORAY_FTZ
`define CORAY_FTZ
`endif
`define FRAC_BITS `CORAY_FRAC
`define NR_LAT 2
`else
`define FRAC_BITS 23
`define NR_LAT 0
`endif

// CORAY_FTZ (defined on the command line) selects the flush-to-zero floating-point variant.
`ifdef CORAY_FTZ
`define CORAY_FTZ_BIT 1'b1
`else
`define CORAY_FTZ_BIT 1'b0
`endif

// CORAY_FP_INREG: every floating-point unit registers its operands (one cycle more each).
`ifdef CORAY_FP_INREG
`define FP_IN 1
`else
`define FP_IN 0
`endif

`ifdef CORAY_NARROW
`define FADD_LAT (7 + `FP_IN)
`else
`define FADD_LAT (6 + `FP_IN)
`endif
// CORAY_MUL_DSP4: each 24 x 24 mantissa product as one `*` (four 18 x 18 DSP blocks); by
// default two DSP blocks and LUTs (two more cycles).
`ifdef CORAY_NARROW
`define FMUL_LAT (4 + `FP_IN)
`elsif CORAY_MUL_DSP4
`define FMUL_LAT (7 + `FP_IN)
`else
`define FMUL_LAT (9 + `FP_IN)
`endif
// Quotient bits per divider stage of the reciprocal (1, 2, 3, 4, 6, 8, 12 or 24).
`ifndef RCP_PER_STAGE
`define RCP_PER_STAGE 1
`endif
`ifdef CORAY_NARROW
// (The narrow divider: 1 + CORAY_FRAC quotient bits, a multiple of RCP_PER_STAGE.)
`define FRCP_LAT (3 + (`CORAY_FRAC + 1) / `RCP_PER_STAGE + `FP_IN)
`else
`define FRCP_LAT (4 + 24 / `RCP_PER_STAGE + `FP_IN)
`endif
// Moller-Trumbore: the narrow variant's rounding of its inputs, 5 adder levels, 3 multiplier
// levels, one reciprocal, the last compare's two registers.
`define MT_LAT (`NR_LAT + 5 * `FADD_LAT + 3 * `FMUL_LAT + `FRCP_LAT + 2)

// Single-precision constants of coray_geom::intersect_triangle.
`define F32_NEG_EDGE_EPS 32'hB58637BD
`define F32_ONE_EDGE_EPS 32'h3F800008

`endif
