#!/usr/bin/env python3
"""Grid search for the provisional gains in trials/provisional/*.toml (the paper gives none;
the shipped trials now carry gains from `aptrial design`, certified contracting).

For each paper subject (1, 3, 5) it runs scenario 2C (p1..p5 each uniform in +-30 %, three 75 g
meals) on a tuning cohort of 1000 lanes with its own seed (TUNING_SEED, never a trial's seed) for
every gain set in the grid, and keeps the set with the highest mean time in range among those
whose lanes never go below 65 mg/dL (an 11 mg/dL margin over the 54 mg/dL requirement) and never
diverge. Usage: cargo build --release && python3 scripts/provisional_gains.py
"""
import itertools, json, os, subprocess, sys, tempfile

TUNING_SEED = 777001
BIN = os.path.join(os.path.dirname(__file__), "..", "target", "release", "aptrial")
GRID = {
    "l1": [-0.02, -0.05, -0.1],
    "l2": [5e-6, 2e-5, 5e-5, 1e-4],
    "k1": [100.0, 200.0, 400.0, 800.0, 1600.0],
    "k2": [0.0, -1e6, -1e7, -3e7],
    "k34": [0.0, -300.0, -1000.0, -3000.0],
}
TRIAL = """
name = "tuning"
seed = {seed}
[[meals]]
time_min = 10.0
carbs_g = 75.0
[[meals]]
time_min = 360.0
carbs_g = 75.0
[[meals]]
time_min = 720.0
carbs_g = 75.0
[variability]
p1 = 0.3
p2 = 0.3
p3 = 0.3
p4 = 0.3
p5 = 0.3
"""
COHORT = """
[[cohorts]]
subject = {subject}
lanes = 1000
target_mg_dl = 120.0
u_max_u_per_h = 10.0
observer_gains = [{l1}, {l2}, 0.0, 0.0]
controller_gains = [{k1}, {k2}, {k34}, {k34}]
"""


def main():
    names = list(GRID)
    combos = [dict(zip(names, v)) for v in itertools.product(*GRID.values())]
    with tempfile.TemporaryDirectory() as tmp:
        for subject in (1, 3, 5):
            text = TRIAL.format(seed=TUNING_SEED) + "".join(
                COHORT.format(subject=subject, **g) for g in combos)
            path = os.path.join(tmp, f"s{subject}.toml")
            open(path, "w").write(text)
            out = os.path.join(tmp, f"out{subject}")
            r = subprocess.run([BIN, "run", path, "--out", out], capture_output=True, text=True)
            if r.returncode != 0:
                sys.exit(r.stderr)
            summary = json.load(open(os.path.join(out, "summary.json")))
            best = None
            for g, c in zip(combos, summary["cohorts"]):
                m = c["metrics"]
                if c["diverged"] or m["min_mg_dl"] is None or m["min_mg_dl"]["min"] < 65.0:
                    continue
                tir = m["tir_pct"]["mean"]
                if best is None or tir > best[0]:
                    best = (tir, g, m["min_mg_dl"]["min"], m["mean_mg_dl"]["mean"])
            print(f"subject {subject}: best {best}")


if __name__ == "__main__":
    main()
