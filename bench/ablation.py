"""Accuracy ablation: ``python -m bench.ablation [--size small] [--rows NAME,...]
[--set OVERRIDES]... [--jsonl F]``.

Each row is the default configuration with some parameters overridden (an energy term off,
the paper's distance or stop rule, another segment length, ...), reconstructed on the
preset's synthetic capture and measured with ``hairocl.evaluate``. Maps, volume and roots
are computed once and reused through the result folder's stamped stages; only what a row
changes is recomputed. One JSON line per row (appended to --jsonl), a table at the end.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

# name -> overrides of the default configuration (issue 5's ablation, then tuning rows)
ROWS: dict[str, list[str]] = {
    "default": [],
    "alpha1=0 (no E_s)": ["growth.alpha1=0"],
    "alpha2=0 (no E_SS)": ["growth.alpha2=0"],
    "alpha3=0 (no E_C)": ["growth.alpha3=0"],
    "alpha4=0 (no E_B)": ["growth.alpha4=0"],
    "paper distance (1-a.b)^2": ["growth.distance=paper"],
    "band stop (ALGORITHM.md's)": ["growth.stop=band"],
    "Ls 2 mm": ["growth.segment_length=0.002"],
    "unobserved stop off": ["growth.unobserved_stop=1.01"],
    "hair-label stop off": ["growth.hair_stop=0"],
    "alpha3=0.003": ["growth.alpha3=0.003"],
    "roots halved (count 5000)": ["roots.count=5000"],
    "alpha4=1 (the 2.5 mm reference's)": ["growth.alpha4=1"],
    "alpha4=10": ["growth.alpha4=10"],
    "scalp_weight=1 (the paper's one E_B weight)": ["growth.scalp_weight=1"],
    "E_B^H weight 10 (scalp_weight=3.333)": ["growth.scalp_weight=3.3333333"],
}
KEYS = ("precision@3mm,30deg", "recall@3mm,30deg", "f1@3mm,30deg", "precision@2mm,20deg",
        "angle_error_deg", "length_ratio", "drift_mm", "drift_still_mm", "drift_truth_mm",
        "motion_error_mm", "motion_truth_mm", "jitter_mm", "jitter_truth_mm", "hairs")
QUIET = ["run.formats=data", "run.previews=false"]


def run_row(cap, overrides: list[str], out: Path, device=None, frames=None) -> dict:
    """Reconstruct with these overrides into out (stages reused) and measure."""
    import hairocl
    from hairocl.evaluate import evaluate
    cfg = hairocl.Config().with_overrides(QUIET + overrides)
    t0 = time.perf_counter()
    s = hairocl.reconstruct(cap, cfg, device=device, progress=False, out=out)
    t_rec = time.perf_counter() - t0
    t0 = time.perf_counter()
    m = evaluate(s, cap, frames)
    rec = {k: round(float(m[k]), 3) for k in KEYS if k in m}
    rec.update(t_rec=round(t_rec, 1), t_eval=round(time.perf_counter() - t0, 1),
               ov=overrides)
    return rec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.ablation")
    ap.add_argument("--size", choices=("small", "paper"), default="small")
    ap.add_argument("--rows", help="comma-separated row names (default: all); "
                    "or 'set:' followed by ;-separated overrides for one custom row")
    ap.add_argument("--set", action="append", default=[], metavar="OVERRIDES",
                    help="a custom row of ;-separated overrides (repeatable; runs after --rows)")
    ap.add_argument("--jsonl", type=Path, help="append one JSON line per row here")
    ap.add_argument("--device")
    ap.add_argument("--work", type=Path, default=Path("/tmp/hairocl-bench"))
    ap.add_argument("--frames", help="frames measured (default all), e.g. 0,1; drift and "
                    "jitter always take every frame")
    ap.add_argument("--capture-frames", type=int, help="a capture of the preset with this many "
                    "frames instead of the preset's (drift needs more than the small one's 4)")
    ap.add_argument("--strand-phase", type=float, help="a capture whose strands move with this "
                    "share of their own phase (SynthSpec.strand_phase; 0 = one coherent wave)")
    a = ap.parse_args(argv)
    import hairocl
    from bench.presets import preset_capture
    a.work.mkdir(parents=True, exist_ok=True)
    cap_path = preset_capture(a.size, a.work, frames=a.capture_frames, strand_phase=a.strand_phase)
    cap = hairocl.load_capture(cap_path)
    if a.rows and a.rows.startswith("set:"):  # the older spelling of one --set row
        a.set, a.rows = [a.rows[4:], *a.set], None
    rows: dict[str, list[str]] = {}
    if a.rows or not a.set:
        names = a.rows.split(",") if a.rows else list(ROWS)
        unknown = [n for n in names if n not in ROWS]
        if unknown:
            ap.error(f"unknown rows {unknown}; known: {list(ROWS)}")
        rows = {n: ROWS[n] for n in names}
    rows.update({"set:" + c: [o for o in c.split(";") if o] for c in a.set})
    frames = [int(f) for f in a.frames.split(",")] if a.frames else None
    out = a.work / ("ablation-" + cap_path.name)
    table = []
    for name, ov in rows.items():
        rec = run_row(cap, ov, out, a.device, frames) | {"row": name}
        print(json.dumps(rec), file=sys.stderr, flush=True)
        if a.jsonl:
            with open(a.jsonl, "a") as f:
                f.write(json.dumps(rec) + "\n")
        table.append(rec)
    cols = ("precision@3mm,30deg", "recall@3mm,30deg", "f1@3mm,30deg", "angle_error_deg",
            "length_ratio", "drift_mm", "drift_still_mm", "drift_truth_mm", "motion_error_mm",
            "jitter_mm", "hairs")
    heads = ("P3", "R3", "F1@3", "angle", "len", "drift", "drift still", "drift truth",
             "motion err", "jitter", "hairs")
    print(f"| row | {' | '.join(heads)} |")
    print("|---|" + "---:|" * len(heads))
    for r in table:
        print(f"| {r['row']} | " + " | ".join(f"{r.get(c, float('nan')):g}" for c in cols) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
