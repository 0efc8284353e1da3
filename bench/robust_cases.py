"""`dieselz robust` on the shipped generator sets: the pass probability under IACS UR M3.2 and
ISO 8528-5 G2 together (every criterion of both), with the inertia ±50 %, the turbocharger's
time constant ±30 % and the injection delay uniform over 0-20 degrees of crank, 100 samples
(Latin hypercube, seed 1), the governor held at the nominal design and redesigned per sample.
Prints a Markdown table with the 95 % Wilson interval and the criterion passed least often.

Run with .venv/bin/python bench/robust_cases.py [SAMPLES].
"""

import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SETS = ("w6l20-genset", "cat3516-genset", "man6l2131-genset", "w6l32-genset")
VARY = (
    "engine.inertia_kgm2=pct:±50",
    "turbocharger.time_constant_s=pct:±30",
    "model.injection_delay_deg=uniform:0:20",
)


def robust(stem, samples, redesign):
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "dieselz", "robust", str(ROOT / "engines" / f"{stem}.toml")]
        cmd += ["--rule", "iacs-m3.2", "--rule", "iso8528-5:G2", "--samples", str(samples), "--seed", "1"]
        for v in VARY:
            cmd += ["--vary", v]
        cmd += ["--jobs", "2", "--no-plots", "--json", "-q", "--out", out]
        cmd += ["--redesign"] if redesign else []
        res = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if res.returncode not in (0, 1):
            raise SystemExit(f"{stem}: exit {res.returncode}: {res.stderr}")
        return json.loads(res.stdout)


def main():
    samples = int(sys.argv[1]) if len(sys.argv) > 1 else 100
    print("| generator set | governor | pass probability [95 % Wilson] | criterion passed least often |")
    print("|---|---|---|---|")
    for stem in SETS:
        for redesign in (False, True):
            rep = robust(stem, samples, redesign)
            lo, hi = rep["interval"]
            least = min(rep["criteria"], key=lambda c: c["pass_probability"])
            name = f"{least['rule']}: {least['name']} ({least['pass_probability']:.3f})"
            print(
                f"| {stem} | {'redesigned' if redesign else 'held'} | {rep['pass_probability']:.3f} "
                f"[{lo:.3f}, {hi:.3f}] | {name} |"
            )


if __name__ == "__main__":
    main()
