// A simulation model of the ECP5's MULT18X18D DSP block in the one mode coray instantiates
// (coray_nmul_core under `SYNTHESIS`): unsigned 18 x 18, operands registered (REG_INPUTA_CLK,
// REG_INPUTB_CLK = "CLK0"), no pipeline register, the product registered (REG_OUTPUT_CLK =
// "CLK0"); CE0 enables every register, RST0 clears them synchronously. Written from Lattice's
// description of the block (FPGA-TN-02205, "ECP5 and ECP5-5G sysDSP Usage Guide") for
// rtl/test.sh, which builds the narrow multiplier with SYNTHESIS defined against it: a check of
// the instance's wiring and latency, not of the silicon. Any other mode stops the simulation.
`default_nettype none
module MULT18X18D #(
    parameter REG_INPUTA_CLK = "NONE",
    parameter REG_INPUTB_CLK = "NONE",
    parameter REG_INPUTC_CLK = "NONE",
    parameter REG_PIPELINE_CLK = "NONE",
    parameter REG_OUTPUT_CLK = "NONE",
    parameter GSR = "ENABLED",
    parameter RESETMODE = "SYNC",
    parameter SOURCEB_MODE = "B_SHIFT",
    parameter MULT_BYPASS = "DISABLED"
) (
    input wire CLK0, CE0, RST0, SIGNEDA, SIGNEDB, SOURCEA, SOURCEB,
    input wire A0, A1, A2, A3, A4, A5, A6, A7, A8, A9, A10, A11, A12, A13, A14, A15, A16, A17,
    input wire B0, B1, B2, B3, B4, B5, B6, B7, B8, B9, B10, B11, B12, B13, B14, B15, B16, B17,
    output wire P0, P1, P2, P3, P4, P5, P6, P7, P8, P9, P10, P11, P12, P13, P14, P15, P16, P17, P18, P19, P20, P21, P22, P23, P24, P25, P26, P27, P28, P29, P30, P31, P32, P33, P34, P35
);
    initial begin
        if (REG_INPUTA_CLK != "CLK0" || REG_INPUTB_CLK != "CLK0" || REG_OUTPUT_CLK != "CLK0"
            || REG_PIPELINE_CLK != "NONE" || REG_INPUTC_CLK != "NONE" || RESETMODE != "SYNC"
            || SOURCEB_MODE != "B_SHIFT" || MULT_BYPASS != "DISABLED" || GSR != "DISABLED")
            $fatal(1, "MULT18X18D model: only the mode coray_nmul_core uses");
    end
    wire [17:0] a = {A17, A16, A15, A14, A13, A12, A11, A10, A9, A8, A7, A6, A5, A4, A3, A2, A1, A0};
    wire [17:0] b = {B17, B16, B15, B14, B13, B12, B11, B10, B9, B8, B7, B6, B5, B4, B3, B2, B1, B0};
    reg [17:0] ra, rb;
    reg [35:0] rp;
    always @(posedge CLK0) begin
        if (RST0) begin
            ra <= 0;
            rb <= 0;
            rp <= 0;
        end else if (CE0) begin
            ra <= a;
            rb <= b;
            rp <= ra * rb;
        end
    end
    wire unused = &{1'b0, SIGNEDA, SIGNEDB, SOURCEA, SOURCEB};
    assign {P35, P34, P33, P32, P31, P30, P29, P28, P27, P26, P25, P24, P23, P22, P21, P20, P19, P18, P17, P16, P15, P14, P13, P12, P11, P10, P9, P8, P7, P6, P5, P4, P3, P2, P1, P0} = rp;
endmodule
`default_nettype wire
