#!/usr/bin/env python3
"""Estimated register-to-register paths of a synthesised ECP5 netlist, before place and route.

nextpnr reports one critical path per clock after routing (10 to 40 minutes for the core here);
this reads Yosys's JSON netlist (rtl/synth.sh's out/fpga/*/core.json, seconds) and lists every
register whose worst incoming path exceeds a budget, by a crude delay model: a fixed routing
delay per net plus a term growing with its fan-out, and the cells' own delays (LUT4 0.24 ns,
carry 0.06 ns a bit pair, flip-flop clock-to-out 0.52 ns: the figures nextpnr's ECP5 speed-6
database gives). It does not know where cells land, so it ranks paths by depth and fan-out,
which is what the routed critical paths of the core have been made of; a routed run decides.

Usage: rtl/synth/paths.py CORE.json [--budget NS] [--top K] [--match SUBSTRING] [--detail]
       rtl/synth/paths.py CORE.json --routed REPORT.json [--budget NS] [--top K]

--routed reads instead the arrival times nextpnr computed after routing, at every endpoint
(its report with --detailed-timing-report, which rtl/synth.sh asks for) and lists the registers
whose inputs arrive later than the budget, by name, with the worst arrival: every failing path's
end, where nextpnr's log shows only the worst one.
"""
import argparse
import json
import math
import re
import sys
from collections import defaultdict

CLK_Q = 0.52
LUT = 0.24
MUX = 0.20
CARRY_IN = 0.40   # an operand into the carry chain
CARRY = 0.06      # CIN to COUT, a pair of bits
CARRY_OUT = 0.30  # CIN to a sum
DPR_READ = 0.60   # distributed RAM, address to data
BRAM_CLK_Q = 3.5  # DP16KD, clock to data out (no output register)
MULT = 4.0        # MULT18X18D without registers, operands to product

ROUTE_BASE = 0.55
ROUTE_FANOUT = 0.20  # per doubling of the fan-out


def short(name):
    """A net name without the cell suffixes Yosys appends (`core.x_LUT4_Z_...` -> `core.x`)."""
    return re.split(r"_(LUT4|CCU2C|TRELLIS|PFUMX|L6MUX)", name)[0]


def register(name):
    """A register's name without its bit or block RAM port index, to group its bits."""
    return re.sub(r"(\[\d+\])+$|_?(DI[AB]|DO[AB]|Q_?)?\d+$", "", name)


def route(fanout):
    return ROUTE_BASE + ROUTE_FANOUT * math.log2(max(fanout, 1))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("netlist")
    ap.add_argument("--budget", type=float, default=None,
                    help="list registers whose path exceeds this (ns; default 8.5 estimated, "
                    "10, the 100 MHz clock's period, routed)")
    ap.add_argument("--top", type=int, default=40, help="at most this many registers")
    ap.add_argument("--match", default=None, help="only endpoints whose name contains this")
    ap.add_argument("--module", default="coray_synth_top")
    ap.add_argument("--detail", action="store_true", help="every net of the worst path, with its driver")
    ap.add_argument("--routed", metavar="REPORT", help="nextpnr's --report JSON with --detailed-timing-report")
    a = ap.parse_args()

    d = json.load(open(a.netlist))
    mods = d["modules"]
    top = mods[a.module]

    # Net names: the shortest visible name per bit.
    names = {}
    for name, nn in top["netnames"].items():
        vis = not nn.get("hide_name", 0)
        for i, b in enumerate(nn["bits"]):
            if isinstance(b, str):
                continue
            label = name if len(nn["bits"]) == 1 else f"{name}[{i}]"
            cur = names.get(b)
            score = (0 if vis else 1, len(label))
            if cur is None or score < cur[0]:
                names[b] = (score, label)
    name = lambda b: names.get(b, ((9, 0), f"net{b}"))[1]

    driver = {}          # net bit -> (cell, port)
    fanout = defaultdict(int)
    cells = top["cells"]
    for cn, c in cells.items():
        for p, bits in c["connections"].items():
            dirn = c["port_directions"].get(p)
            for b in bits:
                if isinstance(b, str):
                    continue
                if dirn == "output":
                    driver[b] = (cn, p)
                else:
                    fanout[b] += 1

    sys.setrecursionlimit(1000000)
    arrival = {}         # net bit -> (ns, previous net bit or None)

    def inputs(c, port):
        """The input nets that reach output `port` of cell c and the delay through it."""
        t = c["type"]
        conn = c["connections"]
        if t == "LUT4":
            return [(b, LUT) for p in "ABCD" for b in conn[p]]
        # (A LUT into its slice's PFUMX and a PFUMX into an L6MUX21 use dedicated wires: no
        # routing, marked by a negative delay.)
        if t == "PFUMX":
            return [(conn["ALUT"][0], -MUX), (conn["BLUT"][0], -MUX), (conn["C0"][0], MUX)]
        if t == "L6MUX21":
            return [(conn["D0"][0], -MUX), (conn["D1"][0], -MUX), (conn["SD"][0], MUX)]
        if t == "CCU2C":
            ops0 = [conn[p][0] for p in ("A0", "B0", "C0", "D0")]
            ops1 = [conn[p][0] for p in ("A1", "B1", "C1", "D1")]
            cin = conn["CIN"][0]
            if port == "S0":
                return [(b, CARRY_IN) for b in ops0] + [(cin, CARRY_OUT)]
            if port == "S1":
                return [(b, CARRY_IN) for b in ops0 + ops1] + [(cin, CARRY_OUT)]
            return [(b, CARRY_IN) for b in ops0 + ops1] + [(cin, CARRY)]
        if t == "TRELLIS_DPR16X4":
            return [(b, DPR_READ) for b in conn["RAD"]]
        if t == "MULT18X18D":
            regd = any(v not in ("NONE", "") for k, v in c["parameters"].items() if k.startswith("REG_"))
            if regd:
                return None
            return [(b, MULT) for p, bits in conn.items()
                    if c["port_directions"][p] == "input" and p[0] in "AB" and p[1:].isdigit()
                    for b in bits]
        if t in mods and t not in ("TRELLIS_FF", "DP16KD"):
            # A kept submodule (coray_and5, coray_take): two levels from any input.
            sub = mods[t]
            return [(b, LUT + route(2) + MUX) for p, bits in conn.items()
                    if sub["ports"][p]["direction"] == "input" for b in bits]
        return None      # a start point

    def start_delay(c):
        t = c["type"]
        if t == "DP16KD":
            return BRAM_CLK_Q
        if t == "MULT18X18D":
            return 1.0
        return CLK_Q

    def arr(b):
        if isinstance(b, str):
            return (0.0, None)
        if b in arrival:
            return arrival[b]
        arrival[b] = (0.0, None)  # loops (none expected) end here
        drv = driver.get(b)
        if drv is None:
            res = (0.0, None)
        else:
            c = cells[drv[0]]
            ins = inputs(c, drv[1])
            if ins is None:
                res = (start_delay(c), None)
            else:
                best = (0.0, None)
                for ib, dl in ins:
                    if isinstance(ib, str):
                        continue
                    t0 = arr(ib)[0]
                    r = route(fanout[ib])
                    if dl < 0 or (c["type"] == "CCU2C" and dl == CARRY):
                        r, dl = 0.0, abs(dl)
                    v = t0 + r + dl
                    if v > best[0]:
                        best = (v, ib)
                res = best
        arrival[b] = res
        return res

    if a.routed:
        if a.budget is None:
            a.budget = 10.0
        routed(a, cells, name)
        return
    if a.budget is None:
        a.budget = 8.5

    # Endpoints: flip-flop inputs, RAM write ports, block RAM inputs.
    ends = []
    for cn, c in cells.items():
        t = c["type"]
        conn = c["connections"]
        if t == "TRELLIS_FF":
            q = conn["Q"][0]
            for p in ("DI", "CE", "LSR", "M"):
                for b in conn.get(p, []):
                    if not isinstance(b, str):
                        ends.append((name(q), p, b))
        elif t in ("TRELLIS_DPR16X4", "DP16KD") or (t == "MULT18X18D" and inputs(c, "P0") is None):
            for p, bits in conn.items():
                if c["port_directions"][p] == "input":
                    for b in bits:
                        if not isinstance(b, str):
                            ends.append((f"{cn.split('.')[0]}:{t}", p, b))

    worst = {}
    for reg, p, b in ends:
        if a.match and a.match not in reg:
            continue
        t, _ = arr(b)
        t += route(fanout[b])
        key = register(reg)
        if key not in worst or t > worst[key][0]:
            worst[key] = (t, reg, p, b)

    rows = sorted(worst.values(), reverse=True)
    over = [r for r in rows if r[0] > a.budget]
    print(f"{len(over)} registers over {a.budget} ns (of {len(rows)}); worst first:")
    for t, reg, p, b in over[: a.top]:
        chain = []
        x = b
        while x is not None:
            chain.append(name(x))
            x = arrival.get(x, (0, None))[1]
        chain.reverse()
        # Collapse runs of anonymous nets.
        shown = []
        for n in chain:
            if n.startswith("$") or n.startswith("net"):
                continue
            n = short(n)
            if not shown or shown[-1] != n:
                shown.append(n)
        print(f"{t:6.2f} ns  {reg}.{p}  levels {len(chain) - 1}: " + " -> ".join(shown))
        if a.detail:
            x = b
            rows_ = []
            while x is not None:
                drv = driver.get(x)
                kind = cells[drv[0]]["type"] + "." + drv[1] if drv else "?"
                rows_.append(f"    {arrival.get(x, (0,))[0]:6.2f}  fanout {fanout[x]:4d}  {kind:18s} {name(x)[:90]}")
                x = arrival.get(x, (0, None))[1]
            print("\n".join(reversed(rows_)))
            a.detail = False


def routed(a, cells, name):
    rep = json.load(open(a.routed))
    timings = rep.get("detailed_net_timings")
    if timings is None:
        sys.exit(f"{a.routed}: no detailed_net_timings (run nextpnr with --detailed-timing-report)")
    worst = {}
    count = 0
    for net in timings:
        for e in net["endpoints"]:
            t = e["delay"]
            if isinstance(t, list):
                t = max(t)
            if t <= a.budget:
                continue
            count += 1
            c = cells.get(e["cell"])
            label = e["cell"]
            if c is not None and c["type"] == "TRELLIS_FF":
                label = name(c["connections"]["Q"][0])
            label = short(label)
            if a.match and a.match not in label:
                continue
            key = register(label)
            w = worst.setdefault(key, [0.0, 0, label, e["port"], net["driver"]])
            w[1] += 1
            if t > w[0]:
                w[0], w[2], w[3], w[4] = t, label, e["port"], net["driver"]
    rows = sorted(worst.values(), reverse=True)
    print(f"{count} endpoints arrive after {a.budget} ns, at {len(rows)} registers; worst first:")
    for t, n, label, port, drv in rows[: a.top]:
        print(f"{t:6.2f} ns  {n:5d} endpoints  {label}.{port}  (last net from {drv[:70]})")


if __name__ == "__main__":
    main()
