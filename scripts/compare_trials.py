#!/usr/bin/env python3
"""Writes trials/compare/*.toml: scenario 2C's cohorts (subjects 1, 3, 5, 100 lanes each, the same
seed, so lane k of cohort i is the same virtual patient in every file) under each controller
(the paper's observer_feedback with its designed gains, open-loop basal, PID, basal-bolus), with
the ideal sensor and pump and with the CGM sensor and quantized pump (their defaults).

PID's gains, per subject, are tuned here the way scripts/provisional_gains.py tuned the first
observer gains: on a tuning cohort of 200 lanes with its own seed (TUNING_SEED, never a trial's),
ideal sensor and pump, over kp = u_b / G (the command doubles basal G mg/dL above target),
ki = kp / Ti and kd = kp Td, keeping the set with the highest mean time in range among those with
no lane below 54 mg/dL and under 1 % of the time below 70. basal_bolus uses its defaults: CR and
CF by the 500 and 1800 rules from twice the daily basal, every meal announced, counted exactly.
Usage: cargo build --release && python3 scripts/compare_trials.py [--table]
(--table: run the written trials and print the README's comparison table, every lane of all
three cohorts pooled; the per-lane means are averaged, as `summary.json` does per cohort.)
"""
import itertools, json, os, re, subprocess, sys, tempfile

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
BIN = os.path.join(ROOT, "target", "release", "aptrial")
TUNING_SEED = 777013
GRID = {
    "g_mg_dl": [100.0, 60.0, 40.0, 25.0, 15.0, 10.0],
    "ti_min": [100.0, 200.0, 400.0, 800.0],
    "td_min": [0.0, 30.0, 60.0, 90.0, 120.0, 180.0, 240.0],
}
DEVICES = {
    "ideal": "",
    "cgm": '[cohorts.sensor]\nkind = "cgm"\n\n[cohorts.pump]\nkind = "quantized"\n',
}

SOURCE = open(os.path.join(ROOT, "trials", "scenario2c.toml")).read()
HEAD, *COHORTS = SOURCE.split("[[cohorts]]")
# the file's own comment on the designed gains is about the observer_feedback cohorts only
HEAD = re.sub(r"# Gains: DESIGNED.*", "", HEAD, flags=re.S).rstrip() + "\n"
HEAD = re.sub(r"^# .*\n", "", HEAD, flags=re.M)


def cohort_base(c):
    """The cohort table up to its controller's table."""
    return "[[cohorts]]" + c.split("[cohorts.controller]")[0].rstrip() + "\n"


def basal_uu_per_min():
    out = subprocess.run([BIN, "validate", os.path.join(ROOT, "trials", "scenario2c.toml")], capture_output=True, check=True)
    return [c["parts"]["controller"]["model"]["operating_point"]["u_b"] for c in json.loads(out.stdout)["cohorts"]]


def pid_table(kp, ki, kd):
    return f'[cohorts.controller]\nkind = "pid"\nkp = {kp!r}\nki = {ki!r}\nkd = {kd!r}\n'


def tune_pid(i, c, u_b):
    best = None
    for g, ti, td in itertools.product(*GRID.values()):
        kp = u_b / g
        table = pid_table(kp, kp / ti, kp * td)
        text = HEAD.replace("seed = 2026", f"seed = {TUNING_SEED}").replace('name = "scenario2c"', 'name = "tuning"')
        text += cohort_base(c).replace("lanes = 100", "lanes = 200") + table
        with tempfile.TemporaryDirectory() as d:
            f = os.path.join(d, "t.toml")
            open(f, "w").write(text)
            r = subprocess.run([BIN, "run", f, "--out", d, "--no-plots", "--quiet"], capture_output=True)
            if r.returncode != 0:
                sys.exit(r.stderr.decode())
            s = json.load(open(os.path.join(d, "summary.json")))
        m = s["cohorts"][0]["metrics"]
        ok = m["min_mg_dl"]["min"] >= 54.0 and m["tbr70_pct"]["mean"] < 1.0 and s["cohorts"][0]["diverged"] == 0
        if ok and (best is None or m["tir_pct"]["mean"] > best[0]):
            best = (m["tir_pct"]["mean"], g, ti, td, table)
    if best is None:
        sys.exit(f"cohort {i}: no PID gain set in the grid passes")
    print(f"cohort {i}: PID G = {best[1]} mg/dL, Ti = {best[2]} min, Td = {best[3]} min: tuning TIR {best[0]:.1f} %")
    return f"# PID tuned by scripts/compare_trials.py (seed {TUNING_SEED}): kp = u_b / {best[1]} mg/dL, Ti = {best[2]} min, Td = {best[3]} min\n" + best[4]


def main():
    u_b = basal_uu_per_min()
    pid = [tune_pid(i, c, u) for i, (c, u) in enumerate(zip(COHORTS, u_b))]
    controllers = {
        "observer_feedback": [("[[cohorts]]" + c).rstrip() + "\n" for c in COHORTS],
        "basal": [cohort_base(c) + '[cohorts.controller]\nkind = "basal"\n' for c in COHORTS],
        "pid": [cohort_base(c) + p for c, p in zip(COHORTS, pid)],
        "basal_bolus": [cohort_base(c) + '[cohorts.controller]\nkind = "basal_bolus"\n' for c in COHORTS],
    }
    for ctl, cohorts in controllers.items():
        for dev, tables in DEVICES.items():
            name = f"{ctl}_{dev}"
            head = HEAD.replace('name = "scenario2c"', f'name = "compare_{name}"')
            head = re.sub(r'description = ".*"', f'description = "Scenario 2C\'s patients, {ctl} controller, {dev} sensor and pump"', head)
            if ctl == "basal_bolus":
                head = head.replace("carbs_g = 75.0", "carbs_g = 75.0\nannounced = true")
            body = "\n".join(c + (("\n" + tables) if tables else "") for c in cohorts)
            text = (
                f"# Written by scripts/compare_trials.py from trials/scenario2c.toml: its patients (seed, cohorts,\n"
                f"# variability, meals), the {ctl} controller, the {dev} sensor and pump. README, \"Comparing controllers\".\n"
                + head + "\n" + body
            )
            text = re.sub(r"\n{3,}", "\n\n", text)
            open(os.path.join(ROOT, "trials", "compare", name + ".toml"), "w").write(text)
            print("wrote", name)


METRICS = [
    ("TIR 70-180 %", "tir_pct"),
    ("TBR<70 %", "tbr70_pct"),
    ("TBR<54 %", "tbr54_pct"),
    ("TAR>180 %", "tar180_pct"),
    ("mean mg/dL", "mean_mg_dl"),
    ("CV %", "cv_pct"),
    ("LBGI", "lbgi"),
    ("HBGI", "hbgi"),
]


def table():
    rows = []
    for ctl in ["observer_feedback", "basal", "pid", "basal_bolus"]:
        for dev in DEVICES:
            with tempfile.TemporaryDirectory() as d:
                f = os.path.join(ROOT, "trials", "compare", f"{ctl}_{dev}.toml")
                r = subprocess.run([BIN, "run", f, "--out", d, "--no-plots", "--quiet"], capture_output=True)
                if r.returncode != 0:
                    sys.exit(r.stderr.decode())
                s = json.load(open(os.path.join(d, "summary.json")))
            cs = s["cohorts"]
            n = sum(c["evaluated"] for c in cs)
            vals = [sum(c["metrics"][k]["mean"] * c["evaluated"] for c in cs) / n for _, k in METRICS]
            ab = sum(c["cvga"][z] for c in cs for z in ("A", "LowerB", "B", "UpperB")) / n * 100.0
            diverged = sum(c["diverged"] for c in cs)
            rows.append((ctl, dev, vals, ab, diverged))
    head = ["controller", "sensor, pump"] + [m for m, _ in METRICS] + ["CVGA A+B %"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for ctl, dev, vals, ab, diverged in rows:
        devs = "ideal" if dev == "ideal" else "CGM, quantized"
        cells = [f"{v:.2f}" if k in ("lbgi", "hbgi") else f"{v:.1f}" for v, (_, k) in zip(vals, METRICS)]
        print(f"| `{ctl}` | {devs} | " + " | ".join(cells) + f" | {ab:.0f} |" + (f" ({diverged} diverged)" if diverged else ""))


if __name__ == "__main__":
    if "--table" in sys.argv:
        table()
    else:
        main()
