#!/usr/bin/env python3
"""Helpers for the LAMMPS reference runs of the vibrated layer (Appendix B of the paper).

Only the standard library is used so that the benchmark needs nothing beyond python3.

Subcommands:
  params                       the model constants and derived quantities, as JSON
  scene N OUT [--seed S]       a LAMMPS data file: N spheres in the mid-plane, lattice + jitter
  loop LOG                     the last "Loop time" line of a LAMMPS log, as JSON
  collide LOG KIND             restitution and contact time of pair (or wall) collisions
  steady FILE                  block-averaged steady temperature from a fix ave/time file
  table DIR                    the side-by-side table from the JSON files written in DIR
"""

import argparse
import json
import math
import os
import random
import re
import sys

# The model of Appendix B: SI units throughout.
SIGMA = 3.0 / 64.0 * 0.0254  # m
RHO_STEEL = 7833.4  # kg/m^3
Y = 1.0e7  # s^-2
GAMMA_N = 200.0  # s^-1
GAMMA_S = 100.0  # s^-1
G = 9.8  # m/s^2
NU = 643.217  # Hz
GAP = 2.00 * SIGMA  # plate separation
RHO_2D = 0.433
GAMMA_DRIVE = 12.5


def params(n=1000, gamma=GAMMA_DRIVE):
    mass = RHO_STEEL * math.pi / 6.0 * SIGMA**3
    omega = 2.0 * math.pi * NU
    t_c = math.pi / math.sqrt(2.0 * Y - GAMMA_N**2)
    t_c_wall = math.pi / math.sqrt(Y - GAMMA_N**2 / 4.0)
    # rho_2D = N / N_max with N_max = 2 L^2 / (sqrt(3) sigma^2), the count of a hexagonally
    # close-packed layer (each sphere's cell there has area sqrt(3)/2 sigma^2).
    side = SIGMA * math.sqrt(math.sqrt(3.0) * n / (2.0 * RHO_2D))
    return {
        "sigma": SIGMA,
        "mass": mass,
        "Y": Y,
        "gamma_n": GAMMA_N,
        "gamma_s": GAMMA_S,
        "g": G,
        "frequency": NU,
        "period": 1.0 / NU,
        "gap": GAP,
        "gamma": gamma,
        "amplitude": gamma * G / omega**2,
        "n": n,
        "side": side,
        "t_c": t_c,
        "dt": t_c / 50.0,
        "e_n_pair": math.exp(-GAMMA_N * t_c),
        "t_c_wall": t_c_wall,
        "e_n_wall": math.exp(-0.5 * GAMMA_N * t_c_wall),
    }


def cmd_params(args):
    print(json.dumps(params(args.n, args.gamma)))


def cmd_scene(args):
    """Square lattice with one site per sphere or a few more, randomly occupied and jittered.

    The lattice spacing exceeds sigma at rho_2D = 0.433 (1.40 sigma for N = 1000), so a jitter of less than
    half the excess keeps every pair apart; all spheres start on the mid-plane with Gaussian
    velocities so that collisions between them break the vertical symmetry at once.
    """
    p = params(args.n)
    rng = random.Random(args.seed)
    k = math.ceil(math.sqrt(args.n))
    a = p["side"] / k
    if a <= SIGMA:
        sys.exit(f"lattice spacing {a} <= sigma: density too high for this placement")
    jitter = 0.45 * (a - SIGMA)
    sites = [(i, j) for i in range(k) for j in range(k)]
    rng.shuffle(sites)
    sites = sites[: args.n]
    z_mid = 0.5 * GAP
    atoms = []
    for i, j in sites:
        x = (i + 0.5) * a + rng.uniform(-jitter, jitter)
        y = (j + 0.5) * a + rng.uniform(-jitter, jitter)
        atoms.append((x, y, z_mid))
    vel = [[rng.gauss(0.0, args.v0) for _ in range(3)] for _ in atoms]
    for c in range(3):
        mean = sum(v[c] for v in vel) / len(vel)
        for v in vel:
            v[c] -= mean
    zlo, zhi = -0.5 * SIGMA, GAP + 0.5 * SIGMA
    with open(args.out, "w") as f:
        f.write(f"vibrated layer, N = {args.n}, rho_2D = {RHO_2D}, seed {args.seed}\n\n")
        f.write(f"{args.n} atoms\n1 atom types\n\n")
        f.write(f"0 {p['side']:.15e} xlo xhi\n0 {p['side']:.15e} ylo yhi\n")
        f.write(f"{zlo:.15e} {zhi:.15e} zlo zhi\n\nAtoms # sphere\n\n")
        for idx, (x, y, z) in enumerate(atoms, 1):
            f.write(f"{idx} 1 {SIGMA:.15e} {RHO_STEEL} {x:.15e} {y:.15e} {z:.15e}\n")
        f.write("\nVelocities\n\n")
        for idx, v in enumerate(vel, 1):
            f.write(f"{idx} {v[0]:.15e} {v[1]:.15e} {v[2]:.15e} 0 0 0\n")


LOOP_RE = re.compile(
    r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms"
)


def loop_time(log):
    with open(log) as f:
        hits = LOOP_RE.findall(f.read())
    if not hits:
        sys.exit(f"{log}: no 'Loop time' line")
    seconds, procs, steps, atoms = hits[-1]
    seconds, procs, steps, atoms = float(seconds), int(procs), int(steps), int(atoms)
    return {
        "seconds": seconds,
        "procs": procs,
        "steps": steps,
        "n": atoms,
        "atom_steps_per_second": atoms * steps / seconds,
    }


def cmd_loop(args):
    out = loop_time(args.log)
    out.update(json.loads(args.extra) if args.extra else {})
    print(json.dumps(out))


def thermo_blocks(log, first_col="Step"):
    """The thermo blocks of a log (one per run), each a list of rows of floats."""
    blocks, inside = [], False
    with open(log) as f:
        for line in f:
            words = line.split()
            if words and words[0] == first_col:
                blocks.append([])
                inside = True
                continue
            if inside:
                try:
                    blocks[-1].append([float(w) for w in words])
                except ValueError:
                    inside = False
    return [b for b in blocks if b]


def one_collision(rows, dt):
    """(e_n, t_c) of one collision: one row per step with step, gap s and ds/dt.

    The free flight is exact, so the contact start and end are interpolated to sub-step
    precision from the last row before and the first row after the contact.
    """
    inside = [i for i, r in enumerate(rows) if r[1] < 0.0]
    if not inside or inside[0] == 0 or inside[-1] + 1 >= len(rows):
        sys.exit("a collision run without a complete contact")
    before, after = rows[inside[0] - 1], rows[inside[-1] + 1]
    v_in, v_out = before[2], after[2]
    t_start = before[0] * dt + before[1] / (-v_in)
    t_end = after[0] * dt - after[1] / v_out
    return -v_out / v_in, t_end - t_start


def cmd_collide(args):
    """Restitution and contact duration averaged over the collision runs of a log.

    Each run is one collision whose contact begins at its own fraction of a step.
    """
    p = params()
    dt = p["dt"]
    blocks = thermo_blocks(args.log)
    if not blocks:
        sys.exit(f"{args.log}: no thermo rows")
    results = [one_collision(b, dt) for b in blocks]
    es = [e for e, _ in results]
    ts = [t for _, t in results]
    kind = args.kind
    out = {
        "kind": kind,
        "dt": dt,
        "phases": len(results),
        "e_n": {
            "measured": sum(es) / len(es),
            "analytic": p["e_n_pair"] if kind == "pair" else p["e_n_wall"],
            "min": min(es),
            "max": max(es),
        },
        "t_c": {
            "measured": sum(ts) / len(ts),
            "analytic": p["t_c"] if kind == "pair" else p["t_c_wall"],
        },
    }
    print(json.dumps(out))


def mean_stderr(samples, min_blocks=16):
    """Mean and Flyvbjerg-Petersen block standard error of a correlated series.

    The series is halved into block means repeatedly; the largest standard-error estimate over
    the levels that still have at least `min_blocks` blocks is taken, which covers the
    correlation between neighbouring samples (the rule kovacsd md steady uses too).
    """
    if len(samples) < 2 * min_blocks:
        sys.exit(f"{len(samples)} samples: at least {2 * min_blocks} needed")
    mean = sum(samples) / len(samples)
    best, x = 0.0, list(samples)
    while len(x) >= min_blocks:
        n = len(x)
        m = sum(x) / n
        var = sum((v - m) ** 2 for v in x) / (n - 1)
        best = max(best, math.sqrt(var / n))
        x = [(x[2 * i] + x[2 * i + 1]) / 2.0 for i in range(n // 2)]
    return mean, best


def cmd_steady(args):
    """Means and block standard errors of T = (m/2)<vx^2 + vy^2>, Tz = m<vz^2> and K.

    Each row of the fix ave/time file is already an average over samples every 5 steps across
    about ten drive cycles, which averages out the within-cycle oscillation.
    """
    cols = [[], [], []]
    with open(args.file) as f:
        for line in f:
            if line.startswith("#") or not line.strip():
                continue
            for c, w in zip(cols, line.split()[1:]):
                c.append(float(w))
    out = {"rows": len(cols[0])}
    for name, c in zip(("T", "Tz", "K"), cols):
        if c:
            value, stderr = mean_stderr(c)
            out[name] = {"value": value, "stderr": stderr}
    out.update(json.loads(args.extra) if args.extra else {})
    print(json.dumps(out))


def load(path):
    if not os.path.exists(path):
        return None
    with open(path) as f:
        text = f.read().strip()
    if not text:
        return None
    # kovacsd may print log lines before its JSON: take the last line that parses.
    for line in reversed(text.splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                pass
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return None


def fmt_rate(x):
    return "—" if x is None else f"{x:.3e}"


def fmt_rel(measured, analytic):
    return f"{measured:.6f} ({(measured - analytic) / analytic:+.1e})"


def bench_run(d, engine, n, k):
    """One speed figure's JSON (None when that run is missing): `engine` is lammps or kovacsd."""
    name = f"lammps_bench_n{n}_p{k}" if engine == "lammps" else f"kovacsd_bench_n{n}_t{k}"
    return load(os.path.join(d, name + ".json"))


def cmd_table(args):
    d = args.dir
    p = params()
    out = []
    out.append("Speed, atom-steps per second (Γ = 12.5, dt = t_c/50; LAMMPS cores = MPI ranks,")
    out.append("kovacsd cores = `--threads`):")
    out.append("")
    out.append("| N | cores | LAMMPS | steps | kovacsd md | steps | kovacsd / LAMMPS |")
    out.append("|---:|---:|---:|---:|---:|---:|---:|")
    for n in args.ns:
        for k in args.threads:
            lmp = bench_run(d, "lammps", n, k)
            ours = bench_run(d, "kovacsd", n, k)
            a = lmp["atom_steps_per_second"] if lmp else None
            b = ours["atom_steps_per_second"] if ours else None
            ratio = f"{b / a:.2f}" if a and b else "—"
            ls = lmp["steps"] if lmp else "—"
            ks = ours["steps"] if ours else "—"
            out.append(f"| {n} | {k} | {fmt_rate(a)} | {ls} | {fmt_rate(b)} | {ks} | {ratio} |")
    out.append("")
    out.append("One layer on k cores against the same engine on one (rate / rate at 1 core):")
    out.append("")
    out.append("| N | cores | LAMMPS | kovacsd md |")
    out.append("|---:|---:|---:|---:|")
    for n in args.ns:
        for k in args.threads:
            if k == 1:
                continue
            cells = []
            for engine in ("lammps", "kovacsd"):
                one = bench_run(d, engine, n, 1)
                many = bench_run(d, engine, n, k)
                cells.append(
                    f"{many['atom_steps_per_second'] / one['atom_steps_per_second']:.2f}"
                    if one and many
                    else "—"
                )
            out.append(f"| {n} | {k} | {cells[0]} | {cells[1]} |")
    out.append("")
    out.append("Head-on collisions at 0.1 m/s, no gravity, averaged over contact phases within a")
    out.append("step (relative deviation from the analytic value in brackets):")
    out.append("")
    out.append("| collision | analytic e_n | LAMMPS e_n | kovacsd e_n | analytic t_c (s) | LAMMPS t_c | kovacsd t_c |")
    out.append("|---|---:|---:|---:|---:|---:|---:|")
    for kind, label in (("pair", "sphere–sphere"), ("wall", "sphere–wall")):
        lmp = load(os.path.join(d, f"lammps_collide_{kind}.json"))
        ours = load(os.path.join(d, f"kovacsd_collide_{kind}.json"))
        e_an = p["e_n_pair"] if kind == "pair" else p["e_n_wall"]
        t_an = p["t_c"] if kind == "pair" else p["t_c_wall"]
        e_an_s = f"{e_an:.6f}"
        if ours and abs(ours["e_n"]["analytic"] - e_an) > 1e-9 * e_an:
            e_an_s += f" (kovacsd says {ours['e_n']['analytic']:.6f})"
        le = fmt_rel(lmp["e_n"]["measured"], e_an) if lmp else "—"
        ke = fmt_rel(ours["e_n"]["measured"], e_an) if ours else "—"
        lt = f"{lmp['t_c']['measured']:.5e} ({(lmp['t_c']['measured'] - t_an) / t_an:+.1e})" if lmp else "—"
        kt = f"{ours['t_c']['measured']:.5e} ({(ours['t_c']['measured'] - t_an) / t_an:+.1e})" if ours else "—"
        out.append(f"| {label} | {e_an_s} | {le} | {ke} | {t_an:.5e} | {lt} | {kt} |")
    out.append("")
    lmp = load(os.path.join(d, "lammps_steady.json"))
    ours = load(os.path.join(d, "kovacsd_steady.json"))
    n = (lmp or ours or {}).get("n", 1000)
    lc = f"{lmp['cycles']} cycles after {lmp['discarded_cycles']}" if lmp else "—"
    kc = (
        f"{ours['cycles'] - ours['discarded_cycles']} cycles after {ours['discarded_cycles']}"
        if ours
        else "—"
    )
    out.append(f"Steady state at Γ = 12.5, N = {n}: T = (m/2)⟨vx² + vy²⟩, Tz = m⟨vz²⟩ (J), horizontal")
    out.append(f"kurtosis K; LAMMPS: {lc}; kovacsd: {kc} (MSER). Agreement: |diff| < 3 σ_combined.")
    out.append("")
    out.append("| quantity | LAMMPS | kovacsd md | diff | diff / σ_comb | agree |")
    out.append("|---|---:|---:|---:|---:|---|")
    for q in ("T", "Tz", "K"):
        a = lmp.get(q) if lmp else None
        b = ours["si"].get(q) if ours else None
        sa = f"{a['value']:.4e} ± {a['stderr']:.1e}" if a else "—"
        sb = f"{b['value']:.4e} ± {b['stderr']:.1e}" if b else "—"
        if a and b:
            comb = math.hypot(a["stderr"], b["stderr"])
            diff = b["value"] - a["value"]
            z = abs(diff) / comb if comb > 0 else float("inf")
            verdict = "yes" if z < 3.0 else "**no**"
            out.append(
                f"| {q} | {sa} | {sb} | {diff / a['value'] * 100:+.2f} % | {z:.2f} | {verdict} |"
            )
        else:
            out.append(f"| {q} | {sa} | {sb} | — | — | — |")
    print("\n".join(out))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("params")
    s.add_argument("--n", type=int, default=1000)
    s.add_argument("--gamma", type=float, default=GAMMA_DRIVE)
    s.set_defaults(func=cmd_params)
    s = sub.add_parser("scene")
    s.add_argument("n", type=int)
    s.add_argument("out")
    s.add_argument("--seed", type=int, default=20260101)
    s.add_argument("--v0", type=float, default=0.03, help="initial velocity spread, m/s")
    s.set_defaults(func=cmd_scene)
    s = sub.add_parser("loop")
    s.add_argument("log")
    s.add_argument("--extra", help="JSON object merged into the output")
    s.set_defaults(func=cmd_loop)
    s = sub.add_parser("collide")
    s.add_argument("log")
    s.add_argument("kind", choices=["pair", "wall"])
    s.set_defaults(func=cmd_collide)
    s = sub.add_parser("steady")
    s.add_argument("file")
    s.add_argument("--extra", help="JSON object merged into the output")
    s.set_defaults(func=cmd_steady)
    s = sub.add_parser("table")
    s.add_argument("dir")
    s.add_argument("--ns", type=int, nargs="+", default=[1000, 10000])
    s.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    s.set_defaults(func=cmd_table)
    args = ap.parse_args()
    args.func(args)


if __name__ == "__main__":
    main()
