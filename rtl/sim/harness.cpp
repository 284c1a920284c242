// The host side of the RTL simulation: the Verilated coray_core, a memory model for its buses,
// and a C interface for the Rust backend (crates/rtl). One model per handle; a handle is used
// by one thread at a time.
//
// The memory model: the task buffer at word address 0, read through two 128-bit buses in
// lockstep; every request is answered MEM_LATENCY cycles later, in order (a pipelined memory
// with no stalls). Results go to a separate result memory, one 4-word result per write.
#include "Vcoray_core.h"
#include "verilated.h"
#include <cstdint>
#include <cstring>
#include <deque>
#include <memory>

namespace {
const uint64_t MEM_LATENCY = 8;

struct Pending {
    uint64_t due;
    uint32_t line0, line1;
};

struct Sim {
    std::unique_ptr<VerilatedContext> ctx;
    std::unique_ptr<Vcoray_core> top;
    uint64_t cycle = 0;
    Sim() : ctx(new VerilatedContext), top(new Vcoray_core(ctx.get(), "coray_core")) { reset(); }
    void reset() {
        top->clk = 0;
        top->rst = 1;
        top->start = 0;
        top->rd_valid = 0;
        for (int i = 0; i < 4; i++) tick();
        top->rst = 0;
        tick();
    }
    void tick() {
        top->clk = 0;
        top->eval();
        top->clk = 1;
        top->eval();
        cycle++;
    }
};
}  // namespace

extern "C" {

// What one task cost, by phase (cycles), and how the decoder judged it.
struct CorayRtlTask {
    uint32_t status, err_batch, err_value, memory_fault;
    uint64_t cycles, decode, rays, tris, drain, write, tests;
};

// Cycles of one batch, by phase.
struct CorayRtlBatch {
    uint64_t decode, rays, tris, drain, write;
};

struct CorayRtlCaps {
    uint32_t pipelines, ray_capacity, ray_bundle, tri_bundle, mem_latency, ftz, frac;
};

void* coray_rtl_open(void) { return new Sim(); }

void coray_rtl_close(void* h) { delete static_cast<Sim*>(h); }

void coray_rtl_caps(void* h, CorayRtlCaps* caps) {
    Sim* s = static_cast<Sim*>(h);
    s->top->eval();
    caps->pipelines = s->top->cap_pipelines;
    caps->ray_capacity = s->top->cap_rays;
    caps->ray_bundle = s->top->cap_ray_bundle;
    caps->tri_bundle = s->top->cap_tri_bundle;
    caps->mem_latency = (uint32_t)MEM_LATENCY;
    caps->ftz = s->top->cap_ftz;
    caps->frac = s->top->cap_frac;
}

// Runs one task to completion. Returns 0 when the core finished (see out->status for a
// refusal), 1 when it accessed memory outside the task or the results (out->memory_fault),
// 2 when it did not finish within max_cycles.
int coray_rtl_run(void* h, const uint32_t* task, uint64_t words, uint32_t* results, uint64_t n_results,
                  CorayRtlTask* out, CorayRtlBatch* batches, uint64_t max_batches, uint64_t max_cycles) {
    Sim* s = static_cast<Sim*>(h);
    Vcoray_core* t = s->top.get();
    memset(out, 0, sizeof(*out));
    std::deque<Pending> pending;
    const uint64_t lines = words / 4;
    auto line = [&](uint32_t l, uint32_t* dst) -> bool {
        if (l >= lines) {
            memset(dst, 0, 16);
            return false;
        }
        memcpy(dst, task + 4 * (uint64_t)l, 16);
        return true;
    };
    t->task_words = (uint32_t)(words > 0xffffffffull ? 0xffffffffull : words);
    t->start = 1;
    uint64_t c0 = s->cycle, nb = 0;
    CorayRtlBatch last{0, 0, 0, 0, 0};
    bool started = false;
    for (;;) {
        // Inputs for this cycle: answers that are due.
        t->rd_valid = 0;
        if (!pending.empty() && pending.front().due <= s->cycle) {
            Pending p = pending.front();
            pending.pop_front();
            uint32_t a[4], b[4];
            bool ok = line(p.line0, a) & line(p.line1, b);
            if (!ok) out->memory_fault = 1;
            memcpy(t->rd0_data.data(), a, 16);
            memcpy(t->rd1_data.data(), b, 16);
            t->rd_valid = 1;
        }
        s->tick();
        if (t->busy) started = true;
        t->start = 0;
        // Outputs registered at this edge.
        if (t->rd_req) pending.push_back({s->cycle + MEM_LATENCY - 1, t->rd0_line, t->rd1_line});
        if (t->wr_en) {
            if (t->wr_index >= n_results) {
                out->memory_fault = 1;
            } else {
                memcpy(results + 4 * (uint64_t)t->wr_index, t->wr_data.data(), 16);
            }
        }
        if (t->batch_done) {
            CorayRtlBatch now{t->cyc_decode, t->cyc_rays, t->cyc_tris, t->cyc_drain, t->cyc_write};
            if (nb < max_batches)
                batches[nb] = {now.decode - last.decode, now.rays - last.rays, now.tris - last.tris,
                               now.drain - last.drain, now.write - last.write};
            nb++;
            last = now;
        }
        if (started && t->done) break;
        if (s->cycle - c0 > max_cycles) {
            s->reset();
            return 2;
        }
    }
    out->status = t->status;
    out->err_batch = t->err_batch;
    out->err_value = t->err_value;
    out->cycles = s->cycle - c0;
    out->decode = t->cyc_decode;
    out->rays = t->cyc_rays;
    out->tris = t->cyc_tris;
    out->drain = t->cyc_drain;
    out->write = t->cyc_write;
    out->tests = t->tests;
    return out->memory_fault ? 1 : 0;
}
}
