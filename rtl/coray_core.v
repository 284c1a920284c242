// The coray co-processor: runs one task of the wire protocol (docs/coprocessor-protocol.md,
// version 1) from a task memory and writes one 4-word result per ray to a result memory.
// The microarchitecture is described in docs/fpga.md. In short:
//
// - Two 128-bit read buses used in lockstep deliver one 8-word beat per cycle (the thesis's
//   eight floats per cycle): bus 0 the even 4-word line, bus 1 the odd one. Requests may be
//   issued every cycle; answers come back in order after any latency (rd_valid marks them, on
//   both buses in the same cycle).
// - This core takes tasks with 1 ray per ray bundle and 8 triangles per triangle bundle, so a
//   ray is one beat and every offset is a multiple of 8 words.
// - Per batch: the control word is checked; the rays are loaded into the on-chip ray buffer
//   (RAY_CAP rays, one per cycle) and their best hits cleared; the triangles stream in, are cut
//   from beats into 9-word triangles and gathered in groups of N; each group meets every ray of
//   the batch, one ray per cycle, in N Moller-Trumbore pipelines (one pair per pipeline per
//   cycle); the N answers for a ray are reduced (smallest t, then lowest triangle index) and
//   merged into the ray's best hit. Any-hit batches stop streaming triangles once every ray hit.
//   The batch then goes to a background writer, which waits for the pipelines to drain and
//   writes its results, one per cycle, while the next batches (BANKS hit banks) proceed; the
//   reader already has the next control word in the FIFO.
// - A task the decoder refuses stops with `status` naming the rule broken, `err_batch` the
//   batch (or 0xFFFFFFFF for the header) and `err_value` the offending word.
// - Cycle counters per phase (decode, rays, triangles, drain, results) and the tests performed.
`include "coray_defs.vh"
`default_nettype none

module coray_core #(
    parameter N = 2,           // Moller-Trumbore pipelines
    parameter RAY_CAP = 512,   // rays the on-chip buffer holds (a power of two)
    parameter FIFO_BEATS = 32, // read-ahead buffer, in beats (a power of two)
    parameter BANKS = 4,       // hit banks: batches in flight between load and write-back (2, 4 or 8)
    parameter MUL3 = 0         // multipliers per pipeline with three DSP blocks (coray_mt)
) (
    input wire clk,
    input wire rst,
    // Control.
    input wire start,                 // pulse: run the task (task_words words at address 0)
    input wire [31:0] task_words,
    output reg busy,
    output reg done,                  // pulse when the task finished or was refused
    output reg [7:0] status,          // 0: ok; else the decoder rule broken (see docs/fpga.md)
    output reg [31:0] err_batch,
    output reg [31:0] err_value,
    // Capabilities, for the host.
    output wire [15:0] cap_pipelines,
    output wire [31:0] cap_rays,
    output wire [7:0] cap_ray_bundle,
    output wire [7:0] cap_tri_bundle,
    output wire cap_ftz,              // subnormals flushed to zero (the CORAY_FTZ variant)
    output wire [7:0] cap_frac,       // fraction bits of the arithmetic (23; CORAY_NARROW: fewer)
    // Read buses: line (4-word) addresses.
    output reg rd_req,
    output reg [29:0] rd0_line,
    output reg [29:0] rd1_line,
    input wire rd_valid,
    input wire [127:0] rd0_data,
    input wire [127:0] rd1_data,
    // Write bus: one result (t, u, v, index; t in the low word) per cycle.
    output reg wr_en,
    output reg [31:0] wr_index,
    output reg [127:0] wr_data,
    // Accounting (cycles since start, by phase) and a pulse at the end of each batch.
    output reg [47:0] cyc_decode,
    output reg [47:0] cyc_rays,
    output reg [47:0] cyc_tris,
    output reg [47:0] cyc_drain,
    output reg [47:0] cyc_write,
    output reg [47:0] tests,
    output reg batch_done
);
    localparam RW = $clog2(RAY_CAP);
    localparam FW = $clog2(FIFO_BEATS);
    localparam BW = $clog2(BANKS);
    assign cap_pipelines = N[15:0];
    assign cap_rays = RAY_CAP[31:0];
    assign cap_ray_bundle = 8'd1;
    assign cap_tri_bundle = 8'd8;
    assign cap_ftz = `CORAY_FTZ_BIT;
    assign cap_frac = `FRAC_BITS;

    // Decoder rules (status codes).
    localparam E_OK = 8'd0, E_MAGIC = 8'd1, E_VERSION = 8'd2, E_PROGRAM = 8'd3, E_LENGTH = 8'd4,
        E_BUNDLES = 8'd5, E_BATCHES = 8'd6, E_RAY_BUNDLES = 8'd7, E_TRI_BUNDLES = 8'd8,
        E_RAY_RANGE = 8'd9, E_TRI_RANGE = 8'd10, E_RESULT_OFFSET = 8'd11, E_RAY_TOTAL = 8'd12,
        E_TRI_TOTAL = 8'd13, E_RAY_CAPACITY = 8'd14, E_ALIGN = 8'd15;

    // ------------------------------------------------------------------------------------
    // The beat reader. The sequencer hands it a plan per batch, at most three jobs, run in
    // this order: the batch's rays, its triangles, and the next batch's control word (so that
    // it waits in the FIFO behind the triangles when the sequencer gets there). Each job reads
    // a number of beats from a word address (a multiple of 8) into the FIFO.
    reg plan_go;                // pulse: take the plan below (the reader's plan is empty then)
    reg [31:0] pl_rays_word, pl_rays_beats, pl_tris_word, pl_tris_beats, pl_ctrl_word;
    reg pl_ctrl;
    // Whether the rays and the triangles jobs have beats (beats != 0), as flip-flops beside the
    // counts: the reader's decisions read no 32-bit compare (one, from p_tris_beats through
    // "the plan is empty" into `busy`, was the routed critical path of the one-pipeline narrow
    // core at 80.4 MHz).
    reg pl_rays_nz, pl_tris_nz;
    reg [31:0] p_rays_word, p_rays_beats, p_tris_word, p_tris_beats, p_ctrl_word;
    reg p_ctrl, p_rays_nz, p_tris_nz;
    reg [29:0] rd_next;         // next line pair (line index of the even line)
    reg [31:0] rd_left;         // beats of the current job not yet requested
    reg cur_tris;               // the current job is the triangles
    // Triangle beats requested and not yet popped by the triangle stream (at most the FIFO's
    // occupancy), for the any-hit early exit: the beats to throw away before the next control
    // word.
    reg [FW:0] owed;
    reg rd_abort;               // any hit: stop requesting triangles (the rest is kept)
    reg [FW:0] rd_outstanding;
    reg [255:0] fifo[0:FIFO_BEATS-1];
    reg [FW-1:0] f_wp, f_rp;
    reg [FW:0] f_count;
    wire f_pop;                 // consumer takes the head this cycle
    wire [255:0] f_head = fifo[f_rp];
    // Whether the FIFO holds a beat, and exactly one, as flip-flops kept beside the count (every
    // pop's decision reads them: a compare of the count there was on the critical path).
    reg f_any, f_one;
    wire f_empty = !f_any;
    // Whether beats of the current job are left to request (rd_left != 0), and whether the FIFO
    // has room for one more beat besides those it holds and those on their way (occ, their sum,
    // below FIFO_BEATS): flip-flops kept beside the counts, so that the request decision reads
    // no adder or compare.
    reg rd_left_nz, room;
    reg [FW:0] occ;
    wire can_req = rd_left_nz && !(rd_abort && cur_tris) && room;
    wire rd_issue = can_req && !plan_go;
    wire plan_empty = !p_rays_nz && !p_tris_nz && !p_ctrl;
    wire rd_idle = !rd_left_nz && rd_outstanding == 0 && plan_empty && !plan_go;
    wire tris_requesting = (cur_tris && rd_left_nz) || p_tris_nz;
    // The counters that the FIFO's pop moves (a late decision: the triangle stream's and the
    // sequencer's) count by choosing among x, x + 1 and x - 1, each made from the register
    // alone, so that the pop meets only a multiplexer: x + up - down, with the pop running into
    // the carry chains, was the two-pipeline core's slowest routed path (owed, occ and
    // f_count, 10.4 to 10.8 ns).
    function [FW:0] updn(input [FW:0] x, input [FW:0] x_p1, input [FW:0] x_m1, input up, input dn);
        updn = up == dn ? x : up ? x_p1 : x_m1;
    endfunction
    wire [FW:0] owed_p1 = owed + 1'b1, owed_m1 = owed - 1'b1;
    wire [FW:0] occ_p1 = occ + 1'b1, occ_m1 = occ - 1'b1;
    wire [FW:0] f_count_p1 = f_count + 1'b1, f_count_m1 = f_count - 1'b1;
    always @(posedge clk) begin
        rd_req <= 1'b0;
        if (rst) begin
            rd_left <= 0;
            rd_left_nz <= 1'b0;
            rd_outstanding <= 0;
            occ <= 0;
            room <= 1'b1;
            f_wp <= 0;
            f_rp <= 0;
            f_count <= 0;
            f_any <= 1'b0;
            f_one <= 1'b0;
            p_rays_nz <= 1'b0;
            p_tris_nz <= 1'b0;
            p_ctrl <= 1'b0;
            cur_tris <= 1'b0;
            owed <= 0;
        end else begin
            if (plan_go) begin
                p_rays_word <= pl_rays_word;
                p_rays_beats <= pl_rays_beats;
                p_tris_word <= pl_tris_word;
                p_tris_beats <= pl_tris_beats;
                p_ctrl_word <= pl_ctrl_word;
                p_ctrl <= pl_ctrl;
                p_rays_nz <= pl_rays_nz;
                p_tris_nz <= pl_tris_nz;
            end else if (can_req) begin
                rd_req <= 1'b1;
                rd0_line <= rd_next;
                rd1_line <= rd_next + 30'd1;
                rd_next <= rd_next + 30'd2;
                rd_left <= rd_left - 1;
                rd_left_nz <= rd_left != 1;
            end else if (rd_abort && cur_tris) begin
                rd_left <= 0;
                rd_left_nz <= 1'b0;
            end else if (!rd_left_nz) begin
                // The next job of the plan.
                if (p_rays_nz) begin
                    rd_next <= p_rays_word[31:2];
                    rd_left <= p_rays_beats;
                    rd_left_nz <= 1'b1;
                    cur_tris <= 1'b0;
                    p_rays_nz <= 1'b0;
                end else if (p_tris_nz) begin
                    rd_next <= p_tris_word[31:2];
                    rd_left <= rd_abort ? 32'd0 : p_tris_beats;
                    rd_left_nz <= !rd_abort;
                    cur_tris <= 1'b1;
                    p_tris_nz <= 1'b0;
                end else if (p_ctrl) begin
                    rd_next <= p_ctrl_word[31:2];
                    rd_left <= 1;
                    rd_left_nz <= 1'b1;
                    cur_tris <= 1'b0;
                    p_ctrl <= 1'b0;
                end
            end
            rd_outstanding <= rd_outstanding + {{FW{1'b0}}, rd_issue} - {{FW{1'b0}}, rd_valid};
            owed <= updn(owed, owed_p1, owed_m1, rd_issue && cur_tris, f_pop && in_tris);
            // occ + issue - pop; a beat is requested only with room, so occ <= FIFO_BEATS.
            occ <= updn(occ, occ_p1, occ_m1, rd_issue, f_pop);
            if (rd_issue && !f_pop) room <= occ < FIFO_BEATS - 1;
            else if (f_pop && !rd_issue) room <= 1'b1;
            if (rd_valid) begin
                fifo[f_wp] <= {rd1_data, rd0_data};
                f_wp <= f_wp + 1'b1;
            end
            if (f_pop) f_rp <= f_rp + 1'b1;
            f_count <= updn(f_count, f_count_p1, f_count_m1, rd_valid, f_pop);
            // (A pop needs a beat, so the count never goes below zero.)
            f_any <= rd_valid || (f_any && !(f_one && f_pop));
            if (rd_valid != f_pop) f_one <= rd_valid ? !f_any : f_count == 2;
        end
    end

    // ------------------------------------------------------------------------------------
    // The batch's rays. Their best hits ({hit, index, v, u, t}) live in BANKS banks (below):
    // batch b uses bank b mod BANKS, so that the next batches load and stream while batch b
    // drains from the pipelines and its results are written.
    // (no_rw_check: a read of the address being written may return anything, which is all the
    // core needs: the rays are written in S_RAYS and read in S_TRIS. Without it Yosys keeps
    // the written word in flip-flops beside the block RAM to return the old one on a
    // collision, with a multiplexer after the block RAM's output.)
    (* no_rw_check *) reg [255:0] ray_mem[0:RAY_CAP-1];

    // ------------------------------------------------------------------------------------
    // The main sequencer.
    // A batch's triangle phase ends in S_TEND, a cycle after the end is seen, so that the
    // hand-over to the writer (the bank's job, the next batch) is not driven from the stream
    // and abort decisions; from there the next batch starts in S_CTRL, skipping S_CTRL_REQ
    // (so that the extra state costs no cycle), unless this was the last batch.
    // A batch's control word is checked over three cycles after it leaves the FIFO (S_CHK1:
    // the sums, S_CHK2: the rules, S_DEC: the first rule broken, or the plan), so that no
    // cycle runs from the FIFO's read through the adders and compares into the decision.
    // The task header likewise (S_HDR: taken from the FIFO into registers, S_HCHK: the rules,
    // S_HDEC: the first rule broken, or the first control word's request).
    localparam S_IDLE = 4'd0, S_HDR = 4'd1, S_CTRL_REQ = 4'd2, S_CTRL = 4'd3, S_RAYS = 4'd4,
        S_TRIS = 4'd5, S_FINISH = 4'd6, S_CHK1 = 4'd7, S_CHK2 = 4'd8, S_DEC = 4'd9,
        S_HCHK = 4'd10, S_HDEC = 4'd11, S_TEND = 4'd12;
    reg [223:0] hdr;
    reg h_magic, h_version, h_program, h_length, h_bundles, h_batches;
    reg [3:0] state;
    reg any_hit;
    reg [31:0] words, n_batches, want_rays, want_tris, ctrl_end;
    reg [31:0] batch, sum_rays, sum_tris;
    reg inc_decode, inc_rays, inc_tris, inc_drain, inc_write;  // the phase counted, a cycle late
    reg issue_q;                // a group met a ray, a cycle late (for `tests`)
    reg [$clog2(N+1)-1:0] issue_n;
    reg last_batch;             // batch + 1 == n_batches, registered
    // The current batch's bank is free (!job_valid[lb]), registered: looked up for the next
    // batch in S_TEND and S_CTRL_REQ, again every cycle of S_CTRL (a bank is freed only by the
    // writer, so the flag can be late, never wrong), so that the control word's pop, the
    // clock enable of every register it loads, reads no bank multiplexer.
    reg ctrl_ok;
    reg [31:0] b_rays, b_tris, b_result;
    reg [31:0] count;           // rays loaded
    // Registered with the control word (S_CTRL, S_CHK1), so that the loader's decisions read
    // flip-flops: b_rays != 0, b_rays == 0 or b_tris == 0 (nothing to test), b_rays - 2, and
    // count == b_rays - 1 (the next ray popped is the last); b_last_m1 also tells the ray
    // walk its last ray a cycle ahead (ray_i == b_rays - 2: no increment before the compare).
    reg b_nz, b_skip, at_lr;
    reg [RW:0] b_last_m1;
    wire [BW-1:0] lb = batch[BW-1:0];  // the current batch's hit bank
    localparam [7:0] DRAIN = `MT_LAT + 9;  // the ray read and its register, the pipelines and their register, the reduction, the merge

    // Write-back jobs, one per bank: a batch handed over waits DRAIN cycles for its last
    // merges, then the writer sends its results, one per cycle, oldest bank first.
    reg [BANKS-1:0] job_valid;
    reg [BANKS-1:0] job_nz;     // the job has rays
    reg [RW:0] job_rays[0:BANKS-1];
    reg [31:0] job_result[0:BANKS-1];
    reg [7:0] job_wait[0:BANKS-1];
    reg [BW-1:0] w_bank;
    reg w_active;
    reg [31:0] w_i;
    // Results of the job still to send (job_rays - w_i) and whether that is not zero: the
    // writer's decisions read a flip-flop rather than a compare of w_i with job_rays.
    reg [RW:0] w_left;
    reg w_nz;

    // The control beat of the current batch, and the rules it must keep (40-bit sums cannot
    // overflow: counts are below 2^32).
    wire [31:0] c_ray_off = f_head[31:0], c_rays = f_head[63:32], c_ray_bundles = f_head[95:64];
    wire [31:0] c_tri_off = f_head[127:96], c_tris = f_head[159:128], c_tri_bundles = f_head[191:160];
    wire [31:0] c_result = f_head[223:192];
    // Latched from it (with b_rays, b_tris, b_result), then its sums and its rules.
    reg [31:0] k_ray_off, k_ray_bundles, k_tri_off, k_tri_bundles, k_tb_want, k_tri_beats;
    reg [39:0] k_ray_end, k_tri_end;
    reg ck_rb, ck_tb, ck_al, ck_rr, ck_tr, ck_res, ck_cap;
    reg k_tris_nz;              // k_tri_bundles != 0

    // Triangle stream state (S_TRIS).
    reg [31:0] tri_beats_left;  // beats of triangles still to pop
    // The gearbox: a ring of 16 words. Beats go into its halves in turn (always whole halves:
    // a beat is 8 words), triangles are cut from the start word on; gb_n words are waiting.
    reg [255:0] gb_h0, gb_h1;   // words 0-7 and 8-15
    reg gb_wh;                  // the half the next beat goes into
    // The word the next triangle starts at, in GB_COPIES identical copies (kept apart from
    // Yosys's merging), each selecting a share of the rotator below: one copy fanning out to
    // all 288 bits' muxes was the routed critical path (13 ns of one net).
    localparam GB_COPIES = 3;
    (* keep *) reg [3:0] gb_rp0;
    (* keep *) reg [3:0] gb_rp1;
    (* keep *) reg [3:0] gb_rp2;
    wire [4*GB_COPIES-1:0] gb_rpc = {gb_rp2, gb_rp1, gb_rp0};
    reg [4:0] gb_n;
    reg gb_ge9;                 // gb_n >= 9: a triangle is there to cut (a flip-flop beside it)
    reg [31:0] tri_seen;        // triangles cut so far (padding included)
    // tri_seen == b_tris - 1 (the next real triangle cut is the last), as a flip-flop moved
    // with tri_seen from a compare with b_tris - 2 (registered with the control word): the
    // increment and the 32-bit compare before seen_all's enable were the slowest routed path
    // of one two-pipeline placement (9.97 ns).
    reg at_lt;
    reg [31:0] b_tris_m2;
    reg b_tris_one;             // b_tris == 1 (with the control word, like b_tris_m2)
    reg [288*N-1:0] fill;       // the group being gathered
    reg [$clog2(N+1)-1:0] fill_n;
    reg [31:0] fill_base;
    reg [288*N-1:0] cur;        // the group meeting the rays
    reg [$clog2(N+1)-1:0] cur_n;
    reg [31:0] cur_base;
    reg cur_valid;
    reg [RW:0] ray_i;           // next ray of the current group
    // Registered a cycle ahead, so that the group decisions below (the critical path into the
    // gearbox) start from flip-flops rather than from 32-bit compares.
    reg b_one;                  // b_rays == 1
    reg at_last;                // ray_i == b_rays - 1 (the group's last ray)
    reg seen_all;               // tri_seen >= b_tris: every real triangle has been cut
    reg beats_nz;               // tri_beats_left != 0
    reg [RW:0] hits_found;      // rays with a hit (any-hit early exit), a cycle late
    reg hit_new_q;
    reg all_hit;                // hits_found == b_rays, a cycle later still
    reg aborting;
    // While aborting, the rest of the requested triangle beats is popped every other cycle
    // (ab_ph), by tri_more (owed != 0) registered in the cycle between, when
    // nothing was popped; ab_end: nothing more to request and everything popped, registered
    // (once true it stays true). No 32-bit compare reaches the FIFO's pop.
    reg ab_ph, tri_more, ab_end;

    // state == S_TRIS, as a flip-flop of its own.
    reg in_tris;
    // state == S_RAYS, and in_tris && !aborting (the stream runs), as flip-flops of their own.
    reg in_rays, tr_run;
    wire cut = in_tris && gb_ge9;                             // a triangle leaves the gearbox
    wire cut_real = cut && !seen_all;                         // and is not padding
    wire fill_full = fill_n == N[$clog2(N+1)-1:0];
    wire stream_done = !beats_nz && !gb_ge9;
    // Move the gathered group to the rays when the current one is finished (or absent).
    wire cur_last = cur_valid && at_last;
    wire cur_free = !cur_valid || cur_last;
    wire promote = tr_run && cur_free && fill_n != 0 && (fill_full || seen_all);
    wire cut_ok = !fill_full || promote;                      // room for the cut triangle
    // The clock enables of the group registers, in GE copies, each for a share of the bits and
    // each made from the flip-flops themselves inside its own instance (coray_grp_en, kept
    // apart so that no synthesis pass merges them), so that a copy placed beside its share
    // reads no shared logic placed elsewhere: one promote net to all of cur's flip-flops was
    // the routed critical path once (10.9 ns of routing), and with three copies fed from
    // shared terms their routes were again the slowest of a placement (11.6 ns: 4.5 ns from
    // the shared term to a copy, 3.9 ns from the copy to its share). fill's slot 0 takes the
    // cut triangle on a promote (it starts the next group) or when the group is empty; its
    // slot k > 0 when k triangles are gathered and no promote.
    wire fill_take = tr_run && gb_ge9 && !seen_all;           // cut_real && !aborting
    wire fill_n0 = fill_n == 0;
    localparam GE = 6;
    wire [GE-1:0] cur_en, fill0_en;
    wire [GE*N-1:0] fillk_en;   // copy e's enable of slot k at bit N * e + k (k >= 1)
    genvar ge;
    generate
        for (ge = 0; ge < GE; ge = ge + 1) begin : g_en
            coray_grp_en #(.N(N)) u_en(.tr_run(tr_run), .cur_valid(cur_valid), .at_last(at_last),
                .seen_all(seen_all), .gb_ge9(gb_ge9), .fill_n(fill_n), .cur_en(cur_en[ge]),
                .fill0_en(fill0_en[ge]), .fillk_en(fillk_en[N*ge+:N]));
        end
    endgenerate
    // Every real triangle's rays found a hit (any-hit): stop the stream.
    wire ab_go = in_tris && any_hit && all_hit && !aborting;
    wire cut_take = cut && (cut_ok || !cut_real || aborting);
    // cut_take in copies made from the flip-flops (coray_cut_en, kept apart like the group
    // enables): one for each copy of the start word and one for the triangle count (the
    // decisions' route into the start word's copies was the slowest of one two-pipeline
    // placement, 10.8 ns).
    wire [GB_COPIES:0] cut_en;
    generate
        for (ge = 0; ge <= GB_COPIES; ge = ge + 1) begin : g_cut
            coray_cut_en #(.N(N)) u_c(.in_tris(in_tris), .gb_ge9(gb_ge9), .fill_n(fill_n),
                .seen_all(seen_all), .aborting(aborting), .cur_valid(cur_valid),
                .at_last(at_last), .cut_take(cut_en[ge]));
        end
    endgenerate
    // The start word moves 9 words round the ring with every cut; the count of triangles cut,
    // and "the next real one is the last" (at_lt) with it. Both start at zero while the rays
    // load (in_rays; none of it is used before S_TRIS).
    always @(posedge clk) begin
        if (in_rays) gb_rp0 <= 0;
        else if (cut_en[0]) gb_rp0 <= gb_rp0 + 4'd9;
        if (in_rays) gb_rp1 <= 0;
        else if (cut_en[1]) gb_rp1 <= gb_rp1 + 4'd9;
        if (in_rays) gb_rp2 <= 0;
        else if (cut_en[2]) gb_rp2 <= gb_rp2 + 4'd9;
        if (in_rays) begin
            tri_seen <= 0;
            seen_all <= 1'b0;
            at_lt <= b_tris_one;
        end else if (cut_en[GB_COPIES]) begin
            tri_seen <= tri_seen + 1;
            at_lt <= tri_seen == b_tris_m2;
            if (at_lt) seen_all <= 1'b1;
        end
    end
    // In S_TRIS the FIFO's head is a triangle beat while fewer have been popped than requested
    // (behind the triangles waits the next control word).
    wire ab_pop = in_tris && aborting && ab_ph && tri_more && !f_empty;
    // Unless aborting, the head is a triangle beat whenever some are left to pop (the rays are
    // all in and the next control word is read behind the last triangle), so the gearbox needs
    // no compare of counters; while aborting, the rest is popped below without the gearbox.
    // After a cut at most 16 - 9 words are left (gb_n <= 16), so a cut always makes room.
    wire pop_tri = tr_run && !f_empty && beats_nz && (cut_take || !gb_ge9);
    // The next word count, and whether it is 9 or more, chosen among the four outcomes made
    // from gb_n beside the decisions (cut and pop, from the decisions only through a 4:1
    // multiplexer: the sum after them into gb_ge9 was 9.8 ns in the two-pipeline core).
    wire [4:0] gb_c = gb_n - 5'd9, gb_p = gb_n + 5'd8, gb_cp = gb_n - 5'd1;
    wire [4:0] gb_next = pop_tri ? (cut_take ? gb_cp : gb_p) : (cut_take ? gb_c : gb_n);
    wire gb_next_ge9 = pop_tri ? (cut_take ? gb_cp >= 5'd9 : gb_p >= 5'd9)
        : (cut_take ? gb_c >= 5'd9 : gb_n >= 5'd9);
    // The triangle at the start word: nine words read round the ring, from registers only, so
    // the decisions above reach the gearbox and the groups only as enables. A rotator in four
    // stages of 2:1 word muxes (by 8, 4, 2, 1 words: 16, 12, 10 and 9 words wide, stage s's
    // word i selected by copy i * GB_COPIES / width of the start word):
    // gb_tri word j = ring word (start + j) mod 16.
    wire [511:0] gb_ring = {gb_h1, gb_h0};
    wire [511:0] gb_s3;
    wire [383:0] gb_s2;
    wire [319:0] gb_s1;
    wire [287:0] gb_tri;
    genvar gi;
    generate
        for (gi = 0; gi < 16; gi = gi + 1) begin : g_s3
            assign gb_s3[32*gi+:32] = gb_rpc[4*(gi*GB_COPIES/16)+3]
                ? gb_ring[32*((gi+8)%16)+:32] : gb_ring[32*gi+:32];
        end
        for (gi = 0; gi < 12; gi = gi + 1) begin : g_s2
            assign gb_s2[32*gi+:32] = gb_rpc[4*(gi*GB_COPIES/12)+2]
                ? gb_s3[32*(gi+4)+:32] : gb_s3[32*gi+:32];
        end
        for (gi = 0; gi < 10; gi = gi + 1) begin : g_s1
            assign gb_s1[32*gi+:32] = gb_rpc[4*(gi*GB_COPIES/10)+1]
                ? gb_s2[32*(gi+2)+:32] : gb_s2[32*gi+:32];
        end
        for (gi = 0; gi < 9; gi = gi + 1) begin : g_s0
            assign gb_tri[32*gi+:32] = gb_rpc[4*(gi*GB_COPIES/9)]
                ? gb_s1[32*(gi+1)+:32] : gb_s1[32*gi+:32];
        end
    endgenerate
    wire pop_ctrl = state == S_CTRL && !f_empty && ctrl_ok;
    wire pop_hdr = state == S_HDR && !f_empty;
    wire pop_ray = state == S_RAYS && !f_empty;
    assign f_pop = pop_tri || pop_ctrl || pop_hdr || pop_ray || ab_pop
        || (state == S_FINISH && !f_empty);
    // A ray popped in S_RAYS is written a cycle later, from registers (the FIFO's read
    // multiplexer into the block RAMs' data inputs was among the two-pipeline core's slowest
    // routed paths, 10.1 ns); the first read of a batch's rays comes cycles after its last
    // write, as the gearbox needs two beats before the first triangle.
    reg rw_en;
    reg [RW-1:0] rw_addr;
    reg [255:0] rw_data;
    always @(posedge clk) begin
        rw_en <= !rst && pop_ray;
        rw_addr <= count[RW-1:0];
        rw_data <= f_head;
        if (rw_en) ray_mem[rw_addr] <= rw_data;
    end
    wire issue = tr_run && cur_valid;
    // The gearbox's halves take a beat under enables in GB_WE copies per half, each for a
    // share of the 256 bits, each made from the flip-flops in an instance of its own
    // (coray_pop_en, like the group enables): pop_tri through one net into all 512
    // flip-flops' clock enables was among the two-pipeline core's slowest routed paths (9.9 to
    // 11.8 ns), and the copies fed from the shared pop_tri still 11.2 ns in one placement.
    localparam GB_WE = 4;
    wire [GB_WE-1:0] gb_we0, gb_we1;
    generate
        for (ge = 0; ge < GB_WE; ge = ge + 1) begin : g_gbw
            coray_pop_en #(.N(N)) u_w(.tr_run(tr_run), .f_any(f_any), .beats_nz(beats_nz),
                .gb_ge9(gb_ge9), .fill_n(fill_n), .cur_valid(cur_valid), .at_last(at_last),
                .seen_all(seen_all), .gb_wh(gb_wh), .we0(gb_we0[ge]), .we1(gb_we1[ge]));
            always @(posedge clk) begin
                if (gb_we0[ge]) gb_h0[256/GB_WE*ge+:256/GB_WE] <= f_head[256/GB_WE*ge+:256/GB_WE];
                if (gb_we1[ge]) gb_h1[256/GB_WE*ge+:256/GB_WE] <= f_head[256/GB_WE*ge+:256/GB_WE];
            end
        end
    endgenerate

    // Result merge (declared here, driven below).
    reg mg_valid;
    wire hit_new;
    reg wb_valid, wb2_valid;
    reg [31:0] wb_i, wb_base, wb2_i, wb2_base;
    reg [BW-1:0] wb2_bank;
    wire [128*BANKS-1:0] wb_q;  // every bank's read data, registered for the writer
    reg [RW-1:0] mg_addr;
    reg mg_hit;
    reg [127:0] mg_val;

    integer k;
    always @(posedge clk) begin
        done <= 1'b0;
        plan_go <= 1'b0;
        wr_en <= 1'b0;
        batch_done <= 1'b0;
        if (rst) begin
            state <= S_IDLE;
            in_rays <= 1'b0;
            in_tris <= 1'b0;
            tr_run <= 1'b0;
            busy <= 1'b0;
            status <= E_OK;
            rd_abort <= 1'b0;
        end else begin
            // The triangle stream starts from here: set up in every cycle of the ray load (none
            // of it is used before S_TRIS), so that these registers' resets and enables come
            // from a flip-flop (in_rays) and not from the decision to go on or the state's
            // decoding (either's fan-out into them was among the two-pipeline core's slowest
            // routed paths, 9.8 to 12 ns). (k_tri_beats: 9 beats per bundle of 8, the control
            // word's check.) S_TRIS's assignments below never meet these (in_rays is 0 there).
            if (in_rays) begin
                tri_beats_left <= k_tri_beats;
                beats_nz <= 1'b1;
                gb_n <= 0;
                gb_ge9 <= 1'b0;
                gb_wh <= 1'b0;
                aborting <= 1'b0;
            end
            case (state)
                S_IDLE: if (start) begin
                    busy <= 1'b1;
                    status <= E_OK;
                    err_batch <= 32'hffffffff;
                    err_value <= 0;
                    cyc_decode <= 0;
                    cyc_rays <= 0;
                    cyc_tris <= 0;
                    cyc_drain <= 0;
                    cyc_write <= 0;
                    tests <= 0;
                    words <= task_words;
                    rd_abort <= 1'b0;
                    job_valid <= 0;
                    w_bank <= 0;
                    w_active <= 1'b0;
                    if (task_words < 32'd8) begin
                        status <= E_LENGTH;
                        err_value <= task_words;
                        state <= S_FINISH;
                    end else begin
                        // The header, as a one-beat control job at word 0.
                        pl_rays_nz <= 1'b0;
                        pl_tris_nz <= 1'b0;
                        pl_ctrl <= 1'b1;
                        pl_ctrl_word <= 0;
                        plan_go <= 1'b1;
                        state <= S_HDR;
                    end
                end
                S_HDR: if (pop_hdr) begin
                    hdr <= f_head[223:0];
                    state <= S_HCHK;
                end
                S_HCHK: begin
                    any_hit <= hdr[48];
                    n_batches <= hdr[95:64];
                    want_rays <= hdr[127:96];
                    want_tris <= hdr[159:128];
                    ctrl_end <= 32'd8 + {hdr[92:64], 3'b0};
                    batch <= 0;
                    sum_rays <= 0;
                    sum_tris <= 0;
                    h_magic <= hdr[31:0] != 32'h4B545243;
                    h_version <= hdr[47:32] != 16'd1;
                    h_program <= hdr[63:49] != 0;
                    h_length <= hdr[191:160] != words;
                    h_bundles <= hdr[207:192] != 16'd1 || hdr[223:208] != 16'd8;
                    h_batches <= {5'b0, hdr[95:64], 3'b0} + 40'd8 > {8'b0, words};
                    state <= S_HDEC;
                end
                S_HDEC: begin
                    if (h_magic) begin
                        status <= E_MAGIC;
                        err_value <= hdr[31:0];
                        state <= S_FINISH;
                    end else if (h_version) begin
                        status <= E_VERSION;
                        err_value <= {16'b0, hdr[47:32]};
                        state <= S_FINISH;
                    end else if (h_program) begin
                        status <= E_PROGRAM;
                        err_value <= {16'b0, hdr[63:48]};
                        state <= S_FINISH;
                    end else if (h_length) begin
                        status <= E_LENGTH;
                        err_value <= hdr[191:160];
                        state <= S_FINISH;
                    end else if (h_bundles) begin
                        status <= E_BUNDLES;
                        err_value <= hdr[223:192];
                        state <= S_FINISH;
                    end else if (h_batches) begin
                        status <= E_BATCHES;
                        err_value <= hdr[95:64];
                        state <= S_FINISH;
                    end else begin
                        // The first control word.
                        pl_rays_nz <= 1'b0;
                        pl_tris_nz <= 1'b0;
                        pl_ctrl <= hdr[95:64] != 0;
                        pl_ctrl_word <= 32'd8;
                        plan_go <= 1'b1;
                        state <= S_CTRL_REQ;
                    end
                end
                S_CTRL_REQ: begin
                    if (batch == n_batches) begin
                        err_batch <= 32'hffffffff;
                        if (sum_rays != want_rays) begin
                            status <= E_RAY_TOTAL;
                            err_value <= want_rays;
                        end else if (sum_tris != want_tris) begin
                            status <= E_TRI_TOTAL;
                            err_value <= want_tris;
                        end
                        state <= S_FINISH;
                    end else begin
                        // Its control word is requested (or already waiting in the FIFO).
                        state <= S_CTRL;
                    end
                    ctrl_ok <= !job_valid[lb];
                end
                S_CTRL: begin
                    ctrl_ok <= !job_valid[lb];
                    if (pop_ctrl) begin
                        b_rays <= c_rays;
                        b_tris <= c_tris;
                        b_result <= c_result;
                        k_ray_off <= c_ray_off;
                        k_ray_bundles <= c_ray_bundles;
                        k_tri_off <= c_tri_off;
                        k_tri_bundles <= c_tri_bundles;
                        count <= 0;
                        err_batch <= batch;
                        state <= S_CHK1;
                    end
                end
                S_CHK1: begin
                    k_ray_end <= {8'b0, k_ray_off} + {5'b0, b_rays, 3'b0};
                    k_tri_end <= {8'b0, k_tri_off} + {2'b0, k_tri_bundles, 6'b0} + {5'b0, k_tri_bundles, 3'b0};
                    k_tb_want <= {3'b0, b_tris[31:3]} + {31'b0, b_tris[2:0] != 0};
                    k_tri_beats <= {k_tri_bundles[28:0], 3'b0} + k_tri_bundles;
                    k_tris_nz <= k_tri_bundles != 0;
                    b_last_m1 <= b_rays[RW:0] - {{(RW - 1) {1'b0}}, 2'd2};
                    // From the latched counts, not the FIFO's head (its read through the 32-bit
                    // zero tests into b_skip was the two-pipeline core's last path above 10 ns).
                    b_one <= b_rays == 1;
                    at_lr <= b_rays == 1;
                    b_tris_one <= b_tris == 1;
                    b_tris_m2 <= b_tris - 32'd2;
                    b_nz <= b_rays != 0;
                    b_skip <= b_rays == 0 || b_tris == 0;
                    state <= S_CHK2;
                end
                S_CHK2: begin
                    ck_rb <= k_ray_bundles != b_rays;
                    ck_tb <= k_tri_bundles != k_tb_want;
                    ck_al <= k_ray_off[2:0] != 0 || k_tri_off[2:0] != 0;
                    ck_rr <= k_ray_off < ctrl_end || k_ray_end > {8'b0, words};
                    ck_tr <= k_tri_off < ctrl_end || k_tri_end > {8'b0, words};
                    ck_res <= b_result != sum_rays;
                    ck_cap <= b_rays > RAY_CAP;
                    state <= S_DEC;
                end
                S_DEC: begin
                    if (ck_rb) begin
                        status <= E_RAY_BUNDLES;
                        err_value <= k_ray_bundles;
                        state <= S_FINISH;
                    end else if (ck_tb) begin
                        status <= E_TRI_BUNDLES;
                        err_value <= k_tri_bundles;
                        state <= S_FINISH;
                    end else if (ck_al) begin
                        status <= E_ALIGN;
                        err_value <= k_ray_off[2:0] != 0 ? k_ray_off : k_tri_off;
                        state <= S_FINISH;
                    end else if (ck_rr) begin
                        status <= E_RAY_RANGE;
                        err_value <= k_ray_off;
                        state <= S_FINISH;
                    end else if (ck_tr) begin
                        status <= E_TRI_RANGE;
                        err_value <= k_tri_off;
                        state <= S_FINISH;
                    end else if (ck_res) begin
                        status <= E_RESULT_OFFSET;
                        err_value <= b_result;
                        state <= S_FINISH;
                    end else if (ck_cap) begin
                        status <= E_RAY_CAPACITY;
                        err_value <= b_rays;
                        state <= S_FINISH;
                    end else begin
                        sum_rays <= sum_rays + b_rays;
                        sum_tris <= sum_tris + b_tris;
                        // The plan: the rays, the triangles (unless nothing would meet them),
                        // the next control word.
                        pl_rays_word <= k_ray_off;
                        pl_rays_beats <= b_rays;
                        pl_rays_nz <= b_nz;
                        pl_tris_word <= k_tri_off;
                        pl_tris_beats <= k_tri_beats;
                        pl_tris_nz <= b_nz && k_tris_nz;
                        pl_ctrl_word <= 32'd16 + {batch[28:0], 3'b0};
                        pl_ctrl <= batch + 1 != n_batches;
                        plan_go <= 1'b1;
                        state <= S_RAYS;
                        in_rays <= 1'b1;
                    end
                end
                S_RAYS: begin
                    // (The triangle stream's set-up: below, under in_rays.)
                    if (pop_ray) begin
                        count <= count + 1;
                        at_lr <= count[RW:0] == b_last_m1;
                    end
                    // (count + 1 == b_rays as a flip-flop, at_lr: no adder or compare before the
                    // decision; count + 1 == b_rays was the routed critical path of the
                    // one-pipeline narrow core at 74.4 MHz. b_rays <= RAY_CAP here.)
                    if (!b_nz || (pop_ray && at_lr)) begin
                        // Rays in; stream the triangles unless nothing would meet them.
                        if (b_skip) begin
                            // Nothing to test: straight to the writer (all misses).
                            job_valid[lb] <= 1'b1;
                            job_nz[lb] <= b_nz;
                            job_rays[lb] <= b_rays[RW:0];
                            job_result[lb] <= b_result;
                            job_wait[lb] <= 8'd1;
                            batch <= batch + 1;
                            batch_done <= 1'b1;
                            state <= S_CTRL_REQ;
                            in_rays <= 1'b0;
                        end else begin
                            state <= S_TRIS;
                            in_rays <= 1'b0;
                            in_tris <= 1'b1;
                            tr_run <= 1'b1;
                        end
                    end
                end
                S_TRIS: begin
                    // The gearbox: cut the triangle at the start word, append a beat.
                    // (The start word and the triangles cut: in the block below the gearbox,
                    // from copies of cut_take.)
                    if (pop_tri) begin
                        tri_beats_left <= tri_beats_left - 1;
                        beats_nz <= tri_beats_left != 1;
                        gb_wh <= !gb_wh;  // (the halves: below, from copied enables)
                        gb_n <= gb_next;
                        gb_ge9 <= gb_next_ge9;
                    end else if (cut_take) begin
                        gb_n <= gb_next;
                        gb_ge9 <= gb_next_ge9;
                    end
                    // Groups (gather, promote, walk the rays): in the blocks below.
                    if (ab_go) begin
                        aborting <= 1'b1;
                        tr_run <= 1'b0;
                        ab_ph <= 1'b0;
                        rd_abort <= 1'b1;
                    end
                    if (aborting) ab_ph <= !ab_ph;
                    if (aborting ? ab_end : (stream_done && !cut && fill_n == 0 && !cur_valid)) begin
                        state <= S_TEND;
                        in_tris <= 1'b0;
                        tr_run <= 1'b0;
                    end
                end
                S_TEND: begin
                    // Hand the batch to the writer and go on with the next one.
                    ctrl_ok <= !job_valid[lb + 1'b1];
                    rd_abort <= 1'b0;
                    job_valid[lb] <= 1'b1;
                    job_nz[lb] <= 1'b1;
                    job_rays[lb] <= b_rays[RW:0];
                    job_result[lb] <= b_result;
                    job_wait[lb] <= DRAIN;
                    batch <= batch + 1;
                    batch_done <= 1'b1;
                    // The next control word, or the end of the task (S_CTRL_REQ's checks).
                    state <= last_batch ? S_CTRL_REQ : S_CTRL;
                end
                S_FINISH: if (rd_idle && !rd_req && f_empty && job_valid == 0 && !plan_go && !wb_valid
                              && !wb2_valid) begin
                    // Done once every result is out; refused tasks also wait for outstanding
                    // reads, so the next task starts clean.
                    busy <= 1'b0;
                    done <= 1'b1;
                    state <= S_IDLE;
                end
                default: state <= S_IDLE;
            endcase
            // Phase counters. Draining and writing overlap the next batch; they count only
            // while the sequencer waits for them (a bank still in use, the end of the task).
            // Which one counts a cycle is registered, and the counter adds it a cycle later
            // (the decision into 48-bit counters' enables was the one-pipeline core's last
            // path above 10 ns); the last cycle of a task counts nothing, so the totals are
            // whole when `done` rises.
            {inc_decode, inc_rays, inc_tris, inc_drain, inc_write} <= 5'b0;
            case (state)
                S_HDR, S_HCHK, S_HDEC, S_CTRL_REQ, S_CHK1, S_CHK2, S_DEC: inc_decode <= 1'b1;
                S_CTRL:
                    if (job_valid[lb]) begin
                        // The bank still holds batch - 2's results.
                        if (w_active) inc_write <= 1'b1;
                        else inc_drain <= 1'b1;
                    end else inc_decode <= 1'b1;
                S_RAYS: inc_rays <= 1'b1;
                S_TRIS, S_TEND: inc_tris <= 1'b1;
                S_FINISH:
                    if (w_active) inc_write <= 1'b1;
                    else if (job_valid != 0) inc_drain <= 1'b1;
                default: ;
            endcase
            if (inc_decode) cyc_decode <= cyc_decode + 1;
            if (inc_rays) cyc_rays <= cyc_rays + 1;
            if (inc_tris) cyc_tris <= cyc_tris + 1;
            if (inc_drain) cyc_drain <= cyc_drain + 1;
            if (inc_write) cyc_write <= cyc_write + 1;
            if (issue_q) tests <= tests + {{(48 - $clog2(N + 1)) {1'b0}}, issue_n};
            // The writer: wait out a job's drain, then one result per cycle (read now from
            // its bank, sent next cycle).
            for (k = 0; k < BANKS; k = k + 1)
                if (job_valid[k] && job_wait[k] != 0) job_wait[k] <= job_wait[k] - 1;
            if (!w_active) begin
                if (job_valid[w_bank] && job_wait[w_bank] == 0) begin
                    w_active <= 1'b1;
                    w_i <= 0;
                    w_left <= job_rays[w_bank];
                    w_nz <= job_nz[w_bank];
                end
            end else if (!w_nz) begin
                w_active <= 1'b0;
                job_valid[w_bank] <= 1'b0;
                w_bank <= w_bank + 1'b1;
            end else begin
                w_i <= w_i + 1;
                w_left <= w_left - 1'b1;
                w_nz <= w_left != 1;
            end
        end
        if (wb2_valid) begin
            wr_en <= 1'b1;
            wr_index <= wb2_base + wb2_i;
            wr_data <= wb_q[128*wb2_bank+:128];
        end
        // Rays of the current batch that found their first hit (any-hit stops when all have).
        hit_new_q <= hit_new;
        issue_q <= issue;
        issue_n <= cur_n;
        last_batch <= batch + 1 == n_batches;
        if (state == S_RAYS) hits_found <= 0;
        else if (hit_new_q) hits_found <= hits_found + 1'b1;
        all_hit <= in_tris && hits_found == b_rays[RW:0];
        tri_more <= owed != 0;
        ab_end <= !tris_requesting && owed == 0;
    end

    // ------------------------------------------------------------------------------------
    // Ray reads for the pipelines: address ray_i now, data and group next cycle.
    reg [255:0] ray_q;
    reg [288*N-1:0] tri_q;
    reg [N-1:0] valid_q;
    reg [RW-1:0] idx_q;
    // The group registers (data only: no reset; promote and the cuts happen only in S_TRIS).
    integer kc;
    always @(posedge clk) begin
        for (kc = 0; kc < GE; kc = kc + 1)
            if (cur_en[kc]) cur[288*N/GE*kc+:288*N/GE] <= fill[288*N/GE*kc+:288*N/GE];
        for (kc = 0; kc < GE; kc = kc + 1)
            if (fill0_en[kc]) fill[288/GE*kc+:288/GE] <= gb_tri[288/GE*kc+:288/GE];
        for (kc = 0; kc < GE * N; kc = kc + 1)
            if (kc % N != 0 && fillk_en[kc])
                fill[288*(kc%N)+288/GE*(kc/N)+:288/GE] <= gb_tri[288/GE*(kc/N)+:288/GE];
    end
    // The group's count in a block of its own, from flip-flops and the decisions only (in the
    // sequencer's case and priority structure it was the two-pipeline core's last path after
    // 10 ns, 10.85 ns). promote and fill_take imply the stream runs (S_TRIS).
    always @(posedge clk) begin
        if (in_rays) fill_n <= 0;
        else if (promote) fill_n <= fill_take ? 1 : 0;
        else if (fill_take && !fill_full) fill_n <= fill_n + 1'b1;
    end
    // The current group's bookkeeping, also in blocks of their own from the flip-flops and the
    // decisions (in the sequencer's case they were among the slowest routed paths of the
    // placements that went badly: ray_i 12.5 ns, the promote into cur_base's and cur_n's
    // enables 11.2 ns). The 66 flip-flops of cur_n, cur_base and fill_base take their enable
    // from a copy of promote of their own (coray_grp_en's cur_en). issue and promote imply the
    // stream runs (S_TRIS); an abort empties the group in the cycle it starts.
    wire cur_en_w;
    coray_grp_en #(.N(N)) u_en_w(.tr_run(tr_run), .cur_valid(cur_valid), .at_last(at_last),
        .seen_all(seen_all), .gb_ge9(gb_ge9), .fill_n(fill_n), .cur_en(cur_en_w),
        .fill0_en(), .fillk_en());
    always @(posedge clk) begin
        if (in_rays || ab_go) cur_valid <= 1'b0;
        else if (promote) cur_valid <= 1'b1;
        else if (issue && cur_last) cur_valid <= 1'b0;
        if (in_rays || promote) ray_i <= 0;
        else if (issue && !cur_last) ray_i <= ray_i + 1'b1;
        if (promote) at_last <= b_one;
        else if (issue && !cur_last) at_last <= ray_i == b_last_m1;  // ray_i + 1 == b_rays - 1
    end
    always @(posedge clk) begin
        if (cur_en_w) begin
            cur_n <= fill_n;
            cur_base <= fill_base;
        end
        if (in_rays) fill_base <= 0;
        else if (cur_en_w) fill_base <= fill_base + {{(32 - $clog2(N + 1)) {1'b0}}, fill_n};
    end
`ifndef SYNTHESIS
    // The copies are the decisions the sequencer takes (checked every cycle in simulation).
    integer kv;
    always @(posedge clk) if (!rst) begin
        for (kv = 0; kv < GE; kv = kv + 1) begin
            if (cur_en[kv] != promote || cur_en_w != promote
                || fill0_en[kv] != (fill_take && (promote || fill_n0)))
                $fatal(1, "coray_core: group enable copy %0d differs", kv);
            if (gb_we0[kv % GB_WE] != (pop_tri && !gb_wh) || gb_we1[kv % GB_WE] != (pop_tri && gb_wh))
                $fatal(1, "coray_core: gearbox enable copy differs");
        end
        for (kv = 0; kv <= GB_COPIES; kv = kv + 1)
            if (cut_en[kv] != cut_take) $fatal(1, "coray_core: cut_take copy %0d differs", kv);
        for (kv = 0; kv < GE * N; kv = kv + 1)
            if (kv % N != 0 && fillk_en[kv] != (fill_take && !promote && fill_n == kv % N))
                $fatal(1, "coray_core: fill slot enable copy %0d differs", kv);
    end
`endif
    reg [31:0] base_q;
    reg [BW-1:0] bank_q;
    integer kq;
    // The ray buffer's read register is the block RAM's own output (5.6 ns clock-to-output on
    // the ECP5): it feeds one more register, level with the rest, and the pipelines take their
    // operands from there (the block RAM into the first stage's carry chain was the routed
    // critical path of the one-pipeline narrow core, 71 MHz).
    reg [255:0] ray_m;
    reg [288*N-1:0] tri_m;
    reg [N-1:0] valid_m;
    reg [RW-1:0] idx_m;
    reg [31:0] base_m;
    reg [BW-1:0] bank_m;
    always @(posedge clk) begin
        ray_m <= ray_mem[ray_i[RW-1:0]];
        tri_m <= cur;
        for (kq = 0; kq < N; kq = kq + 1) valid_m[kq] <= issue && (kq < cur_n);
        idx_m <= ray_i[RW-1:0];
        base_m <= cur_base;
        bank_m <= lb;
        ray_q <= ray_m;
        tri_q <= tri_m;
        valid_q <= valid_m;
        idx_q <= idx_m;
        base_q <= base_m;
        bank_q <= bank_m;
    end

    // The pipelines.
    wire [N-1:0] p_hit;
    wire [32*N-1:0] p_t, p_u, p_v;
    genvar g;
    generate
        for (g = 0; g < N; g = g + 1) begin : pipe
            wire dummy_valid;
            wire [0:0] dummy_tag;
            coray_mt #(.TAGW(1), .MUL3(MUL3)) mt (
                .clk(clk),
                .in_valid(1'b0),
                .in_tag(1'b0),
                .ray(ray_q),
                .tria(tri_q[288*g+:288]),
                .out_valid(dummy_valid),
                .out_tag(dummy_tag),
                .out_hit(p_hit[g]),
                .out_t(p_t[32*g+:32]),
                .out_u(p_u[32*g+:32]),
                .out_v(p_v[32*g+:32])
            );
        end
    endgenerate
    // What travels with the pairs: which pipelines held a triangle, the ray, the group's first
    // triangle index.
    wire [N-1:0] o_valid;
    wire [RW-1:0] o_idx;
    wire [31:0] o_base;
    wire [BW-1:0] o_bank;
    // (One cycle more than the pipelines: their answers pass through a register each, r_*,
    // before the reduction, so that the routes from pipelines placed apart end in flip-flops
    // rather than run on into the compare: the reduction was among the two-pipeline core's
    // slowest paths, 12.6 ns.) With them, each answer's distance as an integer key (key(t)
    // below, -0 as +0), so that the reduction's compares are single carry chains.
    reg [N-1:0] r_hit;
    reg [32*N-1:0] r_t, r_u, r_v, r_k;
    integer m;
    always @(posedge clk) begin
        r_hit <= p_hit;
        r_t <= p_t;
        r_u <= p_u;
        r_v <= p_v;
    end
    generate
        for (g = 0; g < N; g = g + 1) begin : g_rk
            always @(posedge clk) r_k[32*g+:32] <= zkey(p_t[32*g+:32]);
        end
    endgenerate
    coray_delay #(.W(N + BW + RW + 32), .D(`MT_LAT + 1)) dl_tag (
        .clk(clk),
        .d({valid_q, bank_q, idx_q, base_q}),
        .q({o_valid, o_bank, o_idx, o_base})
    );

    // Reduce the N answers for one ray, in two cycles: which pipeline wins (the smallest t; on
    // equal t the lower pipeline, the lower triangle index), registered as s_sel with the
    // answers; then the winner's answer is selected into mg_*. (The compare and the 128-bit
    // selection by its result in one cycle were the two-pipeline core's routed critical path,
    // 11.14 ns into mg_val.)
    reg rd_any;
    reg [$clog2(N+1)-1:0] rd_sel;
    reg [31:0] rd_k;
    always @(*) begin
        rd_any = 1'b0;
        rd_sel = 0;
        rd_k = 0;
        for (m = 0; m < N; m = m + 1)
            if (o_valid[m] && r_hit[m] && (!rd_any || r_k[32*m+:32] < rd_k)) begin
                rd_any = 1'b1;
                rd_sel = m[$clog2(N+1)-1:0];
                rd_k = r_k[32*m+:32];
            end
    end
    reg s_valid, s_hit;
    reg [$clog2(N+1)-1:0] s_sel;
    reg [RW-1:0] s_idx;
    reg [BW-1:0] s_bank;
    reg [31:0] s_base;
    reg [32*N-1:0] s_t, s_u, s_v;
    always @(posedge clk) begin
        s_valid <= |o_valid;
        s_hit <= rd_any;
        s_sel <= rd_sel;
        s_idx <= o_idx;
        s_bank <= o_bank;
        s_base <= o_base;
        s_t <= r_t;
        s_u <= r_u;
        s_v <= r_v;
    end
    wire [31:0] red_t = s_t[32*s_sel+:32], red_u = s_u[32*s_sel+:32], red_v = s_v[32*s_sel+:32];
    wire [31:0] red_j = s_base + {{(32 - $clog2(N + 1)) {1'b0}}, s_sel};

    // Merge into the ray's best hit. Each bank has one read port (the merges of its batch,
    // later the writer) and one write port (the loader's clearing, then merges): never both
    // users at once, as a bank is reloaded only after its results are out.
    wire [129*BANKS-1:0] hm_q;  // each bank's read data
    // The bank is read as the answers leave the pipelines (o_idx), beside the reduction; the
    // read data passes a register of its own per bank (qr, right behind the block RAM: its
    // 5.6 ns clock-to-output through the bank multiplexer into q2 was 10 ns in the
    // two-pipeline core) while the reduced answer waits in mg_*, and reaches q2 through the
    // bank multiplexer as the answer moves to mg2_*, which is compared; mg3_* holds the
    // decision, registered, and writes. The read misses the writes of the four merges ahead of
    // it (the one in mg3 now, last_*: the one before, last2_* and last3_*: the ones before
    // that), so the answer is compared with each of them that wrote the same ray, and with q2,
    // at once: as every write
    // is better than the ray's best before it, the latest is the best, and better than all of
    // them is better than the latest. Whether they are to the same ray is registered a stage
    // ahead, so every compare starts from flip-flops.
    //
    // The compares are of integer keys (key(t) below: the order of the floats' bit patterns
    // made unsigned, one carry chain and no sign or zero cases), with the answer's own key
    // counting -0 as +0, so that -0 and +0 are equal as floats are (and the first stays).
    reg [BW-1:0] mg_bank, wb_bank;
    reg mg2_valid, mg2_hit;
    reg [RW-1:0] mg2_addr;
    reg [BW-1:0] mg2_bank;
    reg [127:0] mg2_val;
    reg [31:0] mg2_ck;          // key(t), -0 as +0
    reg [128:0] q2;
    reg mg3_wr;                 // the decision: mg3_* is written now
    reg [RW-1:0] mg3_addr;
    reg [BW-1:0] mg3_bank;
    reg [127:0] mg3_val;
    reg [31:0] mg3_key;
    reg [RW-1:0] last_addr;
    reg [BW-1:0] last_bank;
    reg [RW-1:0] last2_addr;
    reg [BW-1:0] last2_bank;
    reg [31:0] last_key, last2_key, last3_key;
    reg last_wr, last2_wr;
    reg fw1, fw2, fw3, fw4;     // mg3, last_*, last2_*, last3_* are the same ray (fw2-4: and wrote)
    wire [128:0] cur_q = hm_q[129*mg_bank+:129];
    wire [31:0] q2_key = key(q2[31:0]);
    wire seen = q2[128] || (fw1 && mg3_wr) || fw2 || fw3 || fw4;  // the ray has a hit already
    wire better_closest = (!q2[128] || mg2_ck < q2_key) && (!(fw1 && mg3_wr) || mg2_ck < mg3_key)
        && (!fw2 || mg2_ck < last_key) && (!fw3 || mg2_ck < last2_key)
        && (!fw4 || mg2_ck < last3_key);
    wire merge_wr = mg2_valid && mg2_hit && (any_hit ? !seen : better_closest);
    assign hit_new = mg2_valid && mg2_hit && !seen && mg2_bank == lb;
    // The writer takes a bank's read data through the same register per bank (qr), and
    // chooses the bank a cycle later: the block
    // RAMs through the bank multiplexer into wr_data was the one-pipeline narrow core's last
    // path above 10 ns (10.85 ns, 92.19 MHz). One cycle more per result written, overlapped.
    wire init_en = state == S_RAYS && !f_empty;
    // The clearing write goes to the bank a cycle after the ray is popped (its address and
    // bank registered), so "the FIFO is not empty" does not run into the block RAMs' write
    // ports in the same cycle (the routed critical path). No merge reaches that bank before
    // its triangles are in the pipelines, nor the writer before the drain.
    reg init_q;
    reg [RW-1:0] init_addr;
    reg [BW-1:0] init_bank;
    always @(posedge clk) begin
        init_q <= !rst && init_en;
        init_addr <= count[RW-1:0];
        init_bank <= lb;
    end
    generate
        for (g = 0; g < BANKS; g = g + 1) begin : bank
            // (no_rw_check: a merge reading the ray that the merge four ahead writes in the
            // same cycle takes that write from last3_* (fw4), and the clearing and the writer
            // never meet the merges; see ray_mem.)
            (* no_rw_check *) reg [128:0] hm[0:RAY_CAP-1];
            reg [128:0] q, qr;
            wire [RW-1:0] raddr = (w_active && w_bank == g) ? w_i[RW-1:0] : o_idx;
            assign hm_q[129*g+:129] = qr;
            // One write port: a loaded ray starts with a miss; else a merge's better hit.
            wire init_g = init_q && init_bank == g;
            wire [RW-1:0] waddr = init_g ? init_addr : mg3_addr;
            wire [128:0] wdata = init_g ? {1'b0, 32'hffffffff, 32'h0, 32'h0, 32'h7f800000}
                : {1'b1, mg3_val};
            wire we = init_g || (mg3_wr && mg3_bank == g);
            assign wb_q[128*g+:128] = qr[127:0];
            always @(posedge clk) begin
                q <= hm[raddr];
                if (we) hm[waddr] <= wdata;
                qr <= q;
            end
        end
    endgenerate
    // The order of floats (not NaN) as unsigned integers: negatives reversed below the
    // positives, -0 just below +0.
    function [31:0] key(input [31:0] f);
        key = f[31] ? ~f : {1'b1, f[30:0]};
    endfunction
    // The same with -0 counted as +0 (equal, as floats are).
    function [31:0] zkey(input [31:0] f);
        zkey = f == 32'h80000000 ? 32'h80000000 : key(f);
    endfunction
    always @(posedge clk) begin
        mg_valid <= s_valid;
        mg_addr <= s_idx;
        mg_bank <= s_bank;
        mg_hit <= s_hit;
        mg_val <= {red_j, red_v, red_u, red_t};
        mg2_valid <= mg_valid;
        mg2_hit <= mg_hit;
        mg2_addr <= mg_addr;
        mg2_bank <= mg_bank;
        mg2_val <= mg_val;
        mg2_ck <= zkey(mg_val[31:0]);
        q2 <= cur_q;
        mg3_wr <= !rst && merge_wr;
        mg3_addr <= mg2_addr;
        mg3_bank <= mg2_bank;
        mg3_val <= mg2_val;
        mg3_key <= key(mg2_val[31:0]);
        // At the next compare, mg3_* holds the merge now in mg2, last_* the one now in mg3
        // (if it writes), last2_* the one now in last_*, last3_* the one now in last2_*.
        fw1 <= mg2_addr == mg_addr && mg2_bank == mg_bank;
        fw2 <= mg3_wr && mg3_addr == mg_addr && mg3_bank == mg_bank;
        fw3 <= last_wr && last_addr == mg_addr && last_bank == mg_bank;
        fw4 <= last2_wr && last2_addr == mg_addr && last2_bank == mg_bank;
        last_wr <= mg3_wr;
        last2_wr <= last_wr;
        last2_addr <= last_addr;
        last2_bank <= last_bank;
        last3_key <= last2_key;
        last_addr <= mg3_addr;
        last_bank <= mg3_bank;
        last_key <= mg3_key;
        last2_key <= last_key;
        wb_valid <= w_active && w_nz;
        wb_i <= w_i;
        wb_base <= job_result[w_bank];
        wb_bank <= w_bank;
        wb2_valid <= wb_valid;
        wb2_i <= wb_i;
        wb2_base <= wb_base;
        wb2_bank <= wb_bank;
    end
endmodule

// A copy of the group registers' clock enables (coray_core), from the flip-flops: kept as an
// instance so that each copy drives its own share of the flip-flops. cur_en: promote (the
// gathered group moves to the rays: the current one is finished or absent, and the gathered
// one is full or the last); fill0_en: slot 0 takes the cut triangle (on a promote, or into an
// empty group); fillk_en[k], k >= 1: slot k takes it (k gathered, no promote).
(* keep_hierarchy *)
module coray_grp_en #(parameter N = 2) (
    input wire tr_run, input wire cur_valid, input wire at_last, input wire seen_all,
    input wire gb_ge9, input wire [$clog2(N+1)-1:0] fill_n,
    output wire cur_en, output wire fill0_en, output wire [N-1:0] fillk_en
);
    wire fill_nz = fill_n != 0;
    wire fill_full = fill_n == N[$clog2(N+1)-1:0];
    assign cur_en = tr_run && (!cur_valid || at_last) && fill_nz && (fill_full || seen_all);
    wire take = tr_run && gb_ge9 && !seen_all;
    assign fill0_en = take && (cur_en || !fill_nz);
    genvar k;
    generate
        for (k = 0; k < N; k = k + 1) begin : g_k
            assign fillk_en[k] = k != 0 && take && !cur_en && fill_n == k;
        end
    endgenerate
endmodule

// A copy of cut_take (coray_core: the triangle at the start word leaves the gearbox), from
// the flip-flops: in S_TRIS with nine words or more gathered, when the group has room, or
// moves on now (the current group is finished or absent; fill_n == N so the promote needs
// nothing else: the stream runs unless aborting), or the triangle is padding, or the stream
// is being aborted.
(* keep_hierarchy *)
module coray_cut_en #(parameter N = 2) (
    input wire in_tris, input wire gb_ge9, input wire [$clog2(N+1)-1:0] fill_n,
    input wire seen_all, input wire aborting, input wire cur_valid, input wire at_last,
    output wire cut_take
);
    assign cut_take = in_tris && gb_ge9
        && (fill_n != N[$clog2(N+1)-1:0] || seen_all || aborting || !cur_valid || at_last);
endmodule

// A copy of the gearbox halves' clock enables (coray_core): pop_tri made from the flip-flops
// (the stream runs, the FIFO holds a beat, beats are left, and the ring has room: no triangle
// waits, or it leaves now: the group is not full, or it moves on, or the triangle is
// padding), and the half the beat goes into.
(* keep_hierarchy *)
module coray_pop_en #(parameter N = 2) (
    input wire tr_run, input wire f_any, input wire beats_nz, input wire gb_ge9,
    input wire [$clog2(N+1)-1:0] fill_n, input wire cur_valid, input wire at_last,
    input wire seen_all, input wire gb_wh, output wire we0, output wire we1
);
    wire pop = tr_run && f_any && beats_nz
        && (!gb_ge9 || fill_n != N[$clog2(N+1)-1:0] || !cur_valid || at_last || seen_all);
    assign we0 = pop && !gb_wh;
    assign we1 = pop && gb_wh;
endmodule

`default_nettype wire
