// Shared constants of the coray co-processor RTL: unit latencies (cycles from operands to
// result, one operation accepted per cycle) and the wire protocol's fields.
`ifndef CORAY_DEFS_VH
`define CORAY_DEFS_VH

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

`define FADD_LAT (6 + `FP_IN)
// CORAY_MUL_DSP4: each 24 x 24 mantissa product as one `*` (four 18 x 18 DSP blocks); by
// default two DSP blocks and LUTs (two more cycles).
`ifdef CORAY_MUL_DSP4
`define FMUL_LAT (7 + `FP_IN)
`else
`define FMUL_LAT (9 + `FP_IN)
`endif
// Quotient bits per divider stage of the reciprocal (1, 2, 3, 4, 6, 8, 12 or 24).
`ifndef RCP_PER_STAGE
`define RCP_PER_STAGE 1
`endif
`define FRCP_LAT (4 + 24 / `RCP_PER_STAGE + `FP_IN)
// Moller-Trumbore: 5 adder levels, 3 multiplier levels, one reciprocal, one compare register.
`define MT_LAT (5 * `FADD_LAT + 3 * `FMUL_LAT + `FRCP_LAT + 1)

// Single-precision constants of coray_geom::intersect_triangle.
`define F32_NEG_EDGE_EPS 32'hB58637BD
`define F32_ONE_EDGE_EPS 32'h3F800008

`endif
