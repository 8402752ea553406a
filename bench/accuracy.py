"""Accuracy over many captures: ``python -m bench accuracy [--set dev|quick|ring] [--jsonl F]``.

Renders the third-party grooms of ``../shared/devset/`` and built-in grooms, each in
several looks (``hairocl.synth.looks``), reconstructs each at defaults twice (masks
withheld, so the keying runs; and with the true masks), and writes one JSON line per
run: ``hairocl evaluate``'s keys (``f1@3mm,30deg``, ``length_ratio``, ...) plus
``capture``, ``groom``, ``look``, ``masks_given``, ``stub_share``,
``orientation_error_deg``, ``keying_hair_iou`` and ``stop_reasons`` (and, to say which
stage costs what: ``observed_share``, ``observed_error_deg`` and ``seen_hull_depth_mm``,
Eq. 1-2 read at true hair points; see ``observer_error``; and where the result's
precision goes: ``precision_first_10mm``, ``wrong_direction_share``, ``misplaced_share``
and ``misplaced_in_front_share``, from ``bench.where_lost``). Then a table, the
worst capture first. Captures are made once under ``--work`` and reused.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DEVSET = Path(os.environ.get("HAIROCL_DEVSET", Path(__file__).resolve().parents[2] / "shared" / "devset"))


@dataclass(frozen=True)
class Groom:
    """A groom of the benchmark: files in the dev set (or a built-in style), and how to
    read them (units, axes, follow hairs per guide to reach a head of hair's density)."""

    name: str
    files: tuple = ()
    head: str | None = None
    units: str = "m"
    up: str = "+z"
    face: str = "-y"
    follow: int = 0
    style: str | None = None            # a built-in style instead of files
    hairs: int = 0


# units: ruby is about 2 mm a unit (a 70-unit root cap), fibermesh about 1.3 mm (its
# SOURCES.md guesses 1 mm; 1.3 gives a 14 cm wide head), ratboy is in metres
GROOMS = {
    "ruby": Groom("ruby", ("ruby/ruby_long_hair_16_guide.tfx", "ruby/ruby_short_hair_16_guide.tfx"),
                  "ruby/ruby_head.obj", "0.002", "+y", "+z", follow=9),
    "fibermesh": Groom("fibermesh", ("fibermesh_short/Fibermesh2_hair_Curves.tfx",), None,
                       "0.0013", "+y", "+z", follow=4),
    "ratboy": Groom("ratboy", ("ratboy_mohawk/Ratboy_mohawk.tfx",),
                    "ratboy_mohawk/Ratboy_body.tfxmesh", "m", "+y", "+z", follow=19),
    "wavy": Groom("wavy", style="wavy", hairs=20000),
    "curly": Groom("curly", style="curly", hairs=20000),
    "long": Groom("long", style="long", hairs=20000),
    "bangs": Groom("bangs", style="bangs", hairs=20000),
    "ponytail": Groom("ponytail", style="ponytail", hairs=20000),
    "sparse": Groom("sparse", style="straight", hairs=1500),
    "dense": Groom("dense", style="straight", hairs=60000),
}

SETS = {
    "quick": {"grooms": ("ruby", "fibermesh", "ratboy", "wavy"), "looks": ("studio", "brown-tan"),
              "cameras": 6, "width": 640, "height": 480, "frames": 2, "follow_scale": 0.5},
    "dev": {"grooms": ("ruby", "fibermesh", "ratboy", "wavy", "curly", "long", "bangs",
                       "ponytail", "sparse", "dense"),
            "looks": ("studio", "black", "blond", "brown-tan"),
            "cameras": 12, "width": 640, "height": 480, "frames": 4, "follow_scale": 1.0},
    # the quick set's captures filmed from all around (hairocl.synth.rig.ring_rig), not
    # from one side: the defaults were decided on one-sided rigs (docs/DECISIONS.md,
    # "Cameras all around")
    "ring": {"grooms": ("ruby", "fibermesh", "wavy"), "looks": ("studio", "brown-tan"),
             "cameras": 12, "width": 640, "height": 480, "frames": 2, "follow_scale": 0.5,
             "rig": "ring"},
}


def make(groom: Groom, look: str, s: dict, work: Path, seed: int = 1) -> Path:
    """The capture of one groom in one look (masks withheld), made once. It is rendered
    into a ``.partial`` folder and moved into place when whole, so that a render cut off
    (a dev-set capture takes most of an hour on two cores) is made again, not reused."""
    import hairocl
    rig = s.get("rig", "paper")
    size = f"{s['width']}" + ("" if s["height"] * 4 == s["width"] * 3 else f"x{s['height']}")
    final = work / (f"{groom.name}-{look}-{s['cameras']}c{size}-f{s['frames']}"
                    + ("" if rig == "paper" else f"-{rig}"))
    if (final / "capture.toml").is_file():
        return final
    path = final.with_name(final.name + ".partial")
    shutil.rmtree(path, ignore_errors=True)
    t0 = time.perf_counter()
    common = dict(cameras=s["cameras"], width=s["width"], height=s["height"], frames=s["frames"],
                  look=look, seed=seed, withhold_masks=True, progress=False, rig=rig)
    if groom.style:
        hairocl.synth.make_capture(path, "small", style=groom.style,
                                   hairs=int(groom.hairs * s["follow_scale"]), **common)
    else:
        hairocl.synth.make_capture(
            path, "small", groom=[DEVSET / f for f in groom.files],
            head_mesh=DEVSET / groom.head if groom.head else None, units=groom.units,
            up=groom.up, face=groom.face,
            follow=max(1, int(round(groom.follow * s["follow_scale"]))), **common)
    path.rename(final)
    print(f"synth {final.name}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return final


def true_orientation(cam, positions: np.ndarray) -> np.ndarray:
    """[H, W] image angle in [0, pi) of the front-most true segment at each pixel (NaN
    where no strand falls)."""
    from hairocl.synth.render import HeadView, strand_samples
    H, W = cam.height, cam.width
    hv = HeadView(np.full((H, W), np.inf), np.zeros((H, W, 3)))
    sm = strand_samples(cam, hv, positions)
    uva = cam.project(sm.a)
    uvb = cam.project(sm.b)
    ang = np.mod(np.arctan2(uvb[:, 1] - uva[:, 1], uvb[:, 0] - uva[:, 0]), np.pi)[sm.seg]
    ui = np.clip(np.rint(sm.u), 0, W - 1).astype(np.int64)
    vi = np.clip(np.rint(sm.v), 0, H - 1).astype(np.int64)
    flat = vi * W + ui
    order = np.lexsort((sm.z, flat))                 # per pixel, the nearest sample first
    first = np.r_[True, flat[order][1:] != flat[order][:-1]]
    out = np.full(H * W, np.nan)
    out[flat[order][first]] = ang[order][first]
    return out.reshape(H, W)


def orientation_error(capture, theta: np.ndarray, conf: np.ndarray, cameras=(0, 1, 2)
                      ) -> tuple[float, float]:
    """Median 2D orientation error (deg) of frame 0's maps against the front-most true
    segment, over true hair pixels of a few cameras; and over the more confident half."""
    from hairocl.orientation import angle_error_deg
    G = capture.groundtruth()["positions"][:, 0].astype(np.float64)
    errs, confs = [], []
    for j in cameras:
        if j >= capture.n_cameras:
            continue
        cam = capture.cameras[j]
        t = true_orientation(cam, G)
        hair = capture.mask(j, 0) == 2
        ok = hair & np.isfinite(t)
        errs.append(angle_error_deg(theta[0, j][ok], t[ok]))
        confs.append(conf[0, j][ok])
    e, c = np.concatenate(errs), np.concatenate(confs)
    if not len(e):
        return float("nan"), float("nan")
    return float(np.median(e)), float(np.median(e[c >= np.median(c)]))


def observer_error(capture, volume, theta: np.ndarray, conf: np.ndarray, config=None,
                   device=None, samples: int = 12000, seed: int = 0) -> dict:
    """How well Eq. 1-2 read the hair, on points of the true hair of frame 0 (not the
    reconstruction's): the share the observer gives an orientation, its median 3D angle
    to the true tangent, and the median depth |ld| of the seen true hair inside the hull
    (a one-sided rig's hull is much fatter than the hair; the deeper the hair lies in it,
    the less E_B and the stop rule hold a hair to it)."""
    from hairocl.accuracy import seen_twice
    from hairocl.observe import Observer
    G = capture.groundtruth()["positions"][:, 0].astype(np.float64)
    t = np.diff(G, axis=1)
    n = np.linalg.norm(t, axis=-1)
    seg = np.isfinite(n) & (n > 0)
    pts, tan = G[:, :-1][seg], t[seg] / n[seg][:, None]
    _, seen = seen_twice(capture, pts, 0)   # all of the hair: it hides itself
    pick = np.random.default_rng(seed).choice(len(pts), min(samples, len(pts)), replace=False)
    P, T = pts[pick], tan[pick]
    cfg = config.growth if config is not None else None
    o, used = Observer(volume, theta, conf, cfg, device)(P, np.zeros(len(P), int), T)
    got = used > 0
    err = np.degrees(np.arccos(np.clip(np.abs(np.sum(o * T, axis=1)), 0, 1)))
    depth = volume.ld(pts[seen], 0) if seen.any() else np.array([np.nan])
    got_seen = got & seen[pick]
    return {"observed_share": float(got.mean()),
            "observed_error_deg": float(np.median(err[got])) if got.any() else float("nan"),
            "observed_error_seen_deg": (float(np.median(err[got_seen])) if got_seen.any()
                                        else float("nan")),
            "seen_hull_depth_mm": float(np.median(depth) * 1e3)}


def hair_iou(labels: np.ndarray, given) -> float:
    """Hair IoU of keyed labels [C, F, H, W] against the true masks, over every image."""
    inter = union = 0
    for j in range(labels.shape[0]):
        for k in range(labels.shape[1]):
            a, b = labels[j, k] == 2, given.mask(j, k) == 2
            inter += int((a & b).sum())
            union += int((a | b).sum())
    return inter / union if union else float("nan")


def run_one(path: Path, masks_given: bool, groom: str, look: str, work: Path,
            overrides: list[str], device=None, reuse: bool = False) -> dict:
    """Reconstruct one capture at defaults (and overrides) and measure it. ``reuse`` keeps
    the run folder's hash-stamped stages, so an ablation of later stages' parameters
    recomputes only what they change."""
    import hairocl
    from hairocl.evaluate import evaluate
    given = hairocl.synth.with_true_masks(path)
    cap = hairocl.load_capture(given if masks_given else path)
    truth = hairocl.load_capture(given)
    cfg = hairocl.Config().with_overrides(["run.previews=false", "run.formats=data"]
                                          + list(overrides))
    out = work / "runs" / f"{path.name}-{'masks' if masks_given else 'keyed'}"
    if out.exists():
        for f in out.iterdir():
            if not (reuse and f.name == "stages"):
                shutil.rmtree(f) if f.is_dir() else f.unlink()
    t0 = time.perf_counter()
    strands = hairocl.reconstruct(cap, cfg, device=device, progress=False, out=out)
    seconds = time.perf_counter() - t0
    res = evaluate(strands, truth, frames=[0])
    with np.load(out / "stages" / "maps.npz") as z:
        labels, theta, conf = z["labels"], z["theta"], z["confidence"]
    med, med_conf = orientation_error(truth, theta, conf)
    from hairocl.volume import Volume
    with np.load(out / "stages" / "volume.npz") as z:
        volume = Volume.from_arrays(dict(z), truth.cameras)
    observer = observer_error(truth, volume, theta, conf, cfg, device)
    from bench.where_lost import measure_strands, summary
    lost = summary(measure_strands(strands, truth))
    rep = strands.report
    rec = {"capture": path.name, "groom": groom, "look": look, "masks_given": masks_given,
           **{k: v for k, v in res.items() if not k.startswith(("drift", "motion", "jitter"))},
           "stub_share": rep.get("stub_share"), "orientation_error_deg": med,
           "orientation_error_confident_deg": med_conf, **observer, **lost,
           "keying_hair_iou": 1.0 if masks_given else hair_iou(labels, truth),
           "stop_reasons": rep.get("stop_reasons"), "roots": rep.get("roots"),
           "hairs_seeded": rep.get("hairs_seeded", 0),
           "seconds": seconds, "overrides": list(overrides)}
    if not reuse:
        shutil.rmtree(out / "stages", ignore_errors=True)
    return rec


def table(recs: list[dict]) -> str:
    """Markdown rows, the worst F1 at (3 mm, 30 deg) first."""
    head = ("| capture | masks | F1 | P | R | length | stubs | orient. err ° | keying IoU | "
            "top stop reason |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---|")
    rows = []
    for r in sorted(recs, key=lambda r: r["f1@3mm,30deg"]):
        sr = r.get("stop_reasons") or {}
        tot = sum(sr.values()) or 1
        top = max(sr.items(), key=lambda kv: kv[1]) if sr else ("-", 0)
        rows.append(f"| {r['capture']} | {'given' if r['masks_given'] else 'keyed'} | "
                    f"{r['f1@3mm,30deg']:.3f} | {r['precision@3mm,30deg']:.3f} | "
                    f"{r['recall@3mm,30deg']:.3f} | {r['length_ratio']:.2f} | "
                    f"{r['stub_share']:.2f} | {r['orientation_error_deg']:.1f} | "
                    f"{r['keying_hair_iou']:.3f} | {top[0]} {100 * top[1] / tot:.0f}% |")
    return head + "\n" + "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench accuracy")
    ap.add_argument("--set", dest="set_name", choices=sorted(SETS), default="quick")
    ap.add_argument("--jsonl", type=Path, help="append one JSON line per run here")
    ap.add_argument("--work", type=Path, default=Path("/tmp/hairocl-accuracy"))
    ap.add_argument("--grooms", help="comma-separated grooms (default: the set's); any of "
                                     + ", ".join(GROOMS) + ", at the set's rig")
    ap.add_argument("--looks", help="comma-separated looks (default: the set's)")
    ap.add_argument("--masks", choices=("both", "keyed", "given"), default="both")
    ap.add_argument("--cameras", type=int, help="the rig's camera count (default: the set's)")
    ap.add_argument("--size", help="the rig's image size WxH (default: the set's, 640x480): "
                                   "the same scene at a coarser or finer pixel")
    ap.add_argument("--frames", type=int, help="frames per capture (default: the set's; the "
                                               "noise measure E_N needs at least 3)")
    ap.add_argument("--set-param", dest="overrides", action="append", default=[],
                    help="section.key=value for every run (an ablation row), repeatable")
    ap.add_argument("--reuse", action="store_true",
                    help="keep each run folder's stages: an ablation of roots or growth "
                         "parameters then skips the maps and the volume")
    ap.add_argument("--device")
    a = ap.parse_args(argv)
    s = SETS[a.set_name] if a.cameras is None else {**SETS[a.set_name], "cameras": a.cameras}
    if a.frames is not None:
        if a.frames < 1:
            print(f"--frames: {a.frames} is not a positive frame count", file=sys.stderr)
            return 2
        s = {**s, "frames": a.frames}
    if a.size:
        try:
            w, h = (int(v) for v in a.size.lower().split("x"))
            assert w > 0 and h > 0
        except (ValueError, AssertionError):
            print(f"--size: {a.size!r} is not WxH (for example 480x360)", file=sys.stderr)
            return 2
        s = {**s, "width": w, "height": h}
    if not DEVSET.is_dir():
        print(f"no dev set at {DEVSET} (set HAIROCL_DEVSET)", file=sys.stderr)
        return 2
    grooms = a.grooms.split(",") if a.grooms else list(s["grooms"])
    looks = a.looks.split(",") if a.looks else list(s["looks"])
    unknown = [g for g in grooms if g not in GROOMS]
    if unknown:
        print(f"--grooms: no groom {', '.join(unknown)} (known: {', '.join(GROOMS)})",
              file=sys.stderr)
        return 2
    modes = {"both": (False, True), "keyed": (False,), "given": (True,)}[a.masks]
    a.work.mkdir(parents=True, exist_ok=True)
    recs = []
    for g in grooms:
        for look in looks:
            path = make(GROOMS[g], look, s, a.work)
            for given in modes:
                rec = run_one(path, given, g, look, a.work, a.overrides, a.device, a.reuse)
                recs.append(rec)
                print(f"{rec['capture']:36} {'given' if given else 'keyed'}  "
                      f"F1 {rec['f1@3mm,30deg']:.3f}  length {rec['length_ratio']:.2f}  "
                      f"stubs {rec['stub_share']:.2f}  orient {rec['orientation_error_deg']:.1f}°  "
                      f"IoU {rec['keying_hair_iou']:.3f}  {rec['seconds']:.0f} s",
                      file=sys.stderr, flush=True)
                if a.jsonl:
                    with open(a.jsonl, "a") as f:
                        f.write(json.dumps(rec, default=float) + "\n")
    print(table(recs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
