"""One capture end to end: maps -> volume -> roots -> growth -> noise removal -> Strands.

With ``out``, the run is resumable (hairocl.resume): each stage's output is kept in
OUT/stages/ stamped with the hash of what made it, growth checkpoints as it goes, and the
result folder of DESIGN.md is written at the end, every file atomically.
"""

from __future__ import annotations

import resource
import sys
import time
import warnings
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .capture import Capture
from .config import Config
from .orientation import OrientationBank
from .roots import Roots
from .roots import roots as find_roots
from .segment import segment
from .strands import Strands, end_counts, finish, grow
from .volume import Volume, carve


def orientation_stack(capture: Capture, labels: np.ndarray, config: Config, device=None,
                      progress: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """theta and confidence [F, C, H, W] of every image, one frame's views per launch."""
    bank = OrientationBank(config.orientation, device)
    F, C = capture.n_frames, capture.n_cameras
    H, W = labels.shape[2:]
    theta = np.empty((F, C, H, W), np.float32)
    conf = np.empty((F, C, H, W), np.float32)
    bar = None
    if progress:
        from .progress import bar as progress_bar
        bar = progress_bar(total=F * C, desc="maps", unit="img")
    for k in range(F):
        m = bank([capture.image(j, k) for j in range(C)], labels[:, k])
        theta[k], conf[k] = m.theta, m.confidence
        if bar:
            bar.update(C)
    if bar:
        bar.close()
    return theta, conf


def peak_memory_bytes() -> int:
    """This process's peak resident memory."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(rss if sys.platform == "darwin" else rss * 1024)


SIGNAL_MIN_SHARE = 0.01   # of hair pixels with any orientation confidence, below: no signal
STUB_WARN_SHARE = 0.5     # of kept hairs under 1 cm, above: warn that the result is stubs


def check_signal(capture: Capture, labels: np.ndarray, conf: np.ndarray) -> None:
    """Fail when the hair pixels carry no orientation at all (images without a subject under
    their masks, a blank or saturated sequence): growth would only make stubs."""
    from .errors import CaptureError
    hair = labels.transpose(1, 0, 2, 3) == 2                 # [F, C, H, W] as conf
    n = int(hair.sum())
    share = float((conf[hair] > 0).mean()) if n else 0.0
    if n and share < SIGNAL_MIN_SHARE:
        raise CaptureError(capture.path, f"no orientation signal: {100 * share:.2g}% of the "
                                         f"{n} hair pixels show any strand direction (are the "
                                         f"images blank or flat under their hair masks?)")


def prepare(capture: Capture, config: Config, rt, st, t: dict,
            progress: bool = False) -> tuple:
    """Maps, volume and roots (each loaded when its stamp matches): what growth reads."""
    keep = config.run.keep_stages
    t0 = time.perf_counter()
    a = st.get("maps")
    if a is None:
        labels = segment(capture, config, progress=progress)
        t["segment"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        theta, conf = orientation_stack(capture, labels, config, rt, progress)
        st.put("maps", {"labels": labels, "theta": theta, "confidence": conf}, keep)
        t["orientation"] = time.perf_counter() - t0
    else:
        labels, theta, conf = a["labels"], a["theta"], a["confidence"]
        t["maps_loaded"] = time.perf_counter() - t0
    check_signal(capture, labels, conf)
    t0 = time.perf_counter()
    a = st.get("volume")
    if a is None:
        volume = carve(capture, labels, config, rt, progress)
        st.put("volume", volume.to_arrays(), keep)
    else:
        volume = Volume.from_arrays(a, capture.cameras)
    t["volume"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    a = st.get("roots")
    if a is None:
        r = find_roots(capture, volume, labels, config, rt, maps=(theta[:1], conf[:1]))
        st.put("roots", asdict(r), keep)
    else:
        r = Roots(**a)
    t["roots"] = time.perf_counter() - t0
    return labels, theta, conf, volume, r


def flow_stage(capture: Capture, config: Config, folder, hashes: dict, t: dict,
               progress: bool = False, log=lambda m: None) -> np.ndarray | None:
    """Backward optical flow for E_F (only when growth.alpha5 > 0 and there are frames to
    tie), kept as OUT/stages/flow.npz beside the maps it goes with."""
    from .flow import backward_flow, flow_stamp, uses_flow
    if not uses_flow(config.growth, capture.n_frames):
        return None
    t0 = time.perf_counter()
    stamp = None
    if folder is not None:
        stamp = flow_stamp(hashes.get("maps", ""), config.growth)
        a = folder.load("flow", stamp)
        if a is not None:
            log(f"flow: reusing {folder.path('flow')}")
            t["flow_loaded"] = time.perf_counter() - t0
            return a["flow"]
    flow = backward_flow(capture, config.growth, progress)
    if folder is not None and config.run.keep_stages:
        folder.save("flow", stamp, {"flow": flow})
    t["flow"] = time.perf_counter() - t0
    return flow


def grow_stage(volume: Volume, r: Roots, theta: np.ndarray, conf: np.ndarray, config: Config,
               rt, folder, stamp: str, progress: bool = False, log=lambda m: None,
               name: str = "growth.partial", labels: np.ndarray | None = None,
               flow: np.ndarray | None = None, machinery: tuple | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Growth of these roots, checkpointed under OUT/stages/<name> and resumed from it:
    positions, point counts and stop codes (hairocl.strands.STOP_REASONS). machinery:
    hairocl.strands.growth_machinery's, to share with the seeded hairs."""
    resume = save = None
    if folder is not None:
        resume = folder.load(name, stamp)
        if resume is not None:
            log(f"growth: resuming at segment {int(resume['segment']) + 1} from "
                f"{folder.path(name)}")
        save = lambda state: folder.save(name, stamp, state)  # noqa: E731
    return grow(volume, r, theta, conf, config, rt, progress, resume, save,
                config.run.checkpoint_seconds, labels=labels, flow=flow,
                machinery=machinery)


def check_against_capture(config: Config, capture: Capture) -> None:
    """The parameters that name a capture's frames or cameras, checked before any stage runs
    (ConfigError)."""
    from .config import ConfigError
    from .export import parse_frames
    for key, n, what in (("preview_frames", capture.n_frames, "frames"),
                         ("preview_cameras", capture.n_cameras, "cameras")):
        spec = getattr(config.run, key)
        if spec:
            try:
                parse_frames(spec, n, what)
            except ValueError as exc:
                raise ConfigError(f"run.{key}: {exc} in {capture.path}") from None


def reconstruct(capture: Capture, config: Config | None = None, device=None,
                progress: bool = True, out: str | Path | None = None,
                force: bool = False) -> Strands:
    """Strands of a capture, with a report of parameters, device, seconds per stage, counts.

    out: also write the result folder there, reusing the stages a previous run on the same
    capture finished (and growth's checkpoint); force: replace another capture's results.
    The steps are hairocl.pipeline.Pipeline's, run in order.
    """
    from .pipeline import Pipeline
    with Pipeline(capture, config, device, out, force, progress) as pl:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            p = pl.prepare()
            g = pl.grow(p)
        for w in caught:
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
        strands = pl.finish(g, p.roots, p.labels,
                            [f"{w.category.__name__}: {w.message}" for w in caught])
        if pl.folder is not None:
            pl.write(strands)
    return strands


def growth_summary(count: np.ndarray, stop: np.ndarray, kept: np.ndarray, ls: float) -> dict:
    """Why hairs stopped (every grown hair, by STOP_REASONS) and how long the kept ones are
    (a histogram in millimetres, 1 cm stubs first), for report.json."""
    from .strands import STOP_REASONS
    codes = np.bincount(np.asarray(stop, np.int64), minlength=len(STOP_REASONS))
    length_mm = (np.asarray(count)[kept] - 1) * ls * 1e3
    edges = [0, 10, 20, 50, 100, 150, 200, 300, 500, 1000]
    hist, _ = np.histogram(length_mm, bins=edges + [np.inf])
    return {"stop_reasons": {n: int(c) for n, c in zip(STOP_REASONS, codes)},
            "length_histogram_mm": {"edges": edges, "counts": hist.astype(int).tolist()},
            "stub_share": float(np.mean(length_mm < 10)) if len(length_mm) else 0.0}


def conclude(capture: Capture, config: Config, positions: np.ndarray, count: np.ndarray,
             r: Roots, device_name: str, t: dict, warns: list, st, hashes: dict,
             stop: np.ndarray | None = None, labels: np.ndarray | None = None) -> Strands:
    """Noise measure and removal, each hair's colour from the views (labels: the
    segmentation, so that only hair pixels count), capture metadata and the report."""
    from .colour import view_colours
    t0 = time.perf_counter()
    off_hair = unobserved = 0
    if stop is not None:
        count, drop, unseen = end_counts(count, stop, config.noise, config.growth.segment_length)
        off_hair, unobserved = int(drop.sum()), int(unseen.sum())
    strands = finish(positions, count, config)
    strands.report["hairs_off_hair"] = off_hair
    strands.report["hairs_unobserved_stub"] = unobserved
    strands.report["hairs_seeded"] = int(np.sum(strands.root_index >= len(r)))
    strands.root_colours = view_colours(capture, positions, count, labels)
    if stop is not None:
        strands.report.update(growth_summary(count, stop, strands.root_index,
                                             config.growth.segment_length))
        stubs = strands.report["stub_share"]
        if len(strands) and stubs > STUB_WARN_SHARE:
            msg = (f"{100 * stubs:.0f}% of the kept hairs are stubs under 1 cm: most roots saw "
                   f"no hair to follow (report.json's stop_reasons say why)")
            warnings.warn(msg, stacklevel=2)
            warns = warns + [f"UserWarning: {msg}"]
    t["noise"] = time.perf_counter() - t0
    strands.frame_numbers = np.asarray(capture.frames)
    strands.fps, strands.up = capture.fps, np.asarray(capture.up, float)
    strands.report.update({
        "capture": str(capture.path), "device": device_name, "frames": capture.n_frames,
        "cameras": capture.n_cameras, "roots": len(r), "roots_observed": int(r.observed.sum()),
        "seconds": t, "peak_memory_bytes": peak_memory_bytes(), "warnings": warns,
        "stages_reused": st.reused if st is not None else [], "stage_hashes": hashes,
        "config": config.to_dict()})
    return strands


def outputs_stamp(hashes: dict, config: Config) -> str:
    """What a finished result folder's report.json carries as outputs_hash."""
    import hashlib
    import json
    return hashlib.sha256(json.dumps([hashes, config.to_dict()], sort_keys=True).encode()
                          ).hexdigest()[:16]


def is_finished(capture: Capture, out: str | Path, config: Config) -> bool:
    """Whether OUT already holds this run's complete result (nothing would be recomputed)."""
    import json
    from .resume import stage_hashes
    rp = Path(out) / "report.json"
    if not rp.is_file():
        return False
    try:
        rep = json.loads(rp.read_text())
    except ValueError:
        return False
    hashes = stage_hashes(capture, config)
    if rep.get("outputs_hash") != outputs_stamp(hashes, config):
        return False
    fm = [f.strip() for f in config.run.formats.split(",") if f.strip()]
    names = {"data": "strands.npz", "usd": "strands.usdc", "ply": "strands.ply"}
    return all((Path(out) / names[f]).is_file() for f in fm if f in names)


def output_files(out: Path, strands: Strands, config: Config) -> list[Path]:
    """The files a result folder must hold for these strands and run settings."""
    fm = [f.strip() for f in config.run.formats.split(",") if f.strip()]
    files = [out / "report.json", out / "config.toml"]
    files += [out / n for f, n in (("data", "strands.npz"), ("usd", "strands.usdc"),
                                   ("ply", "strands.ply")) if f in fm]
    if "hair" in fm:
        files += [out / "hair" / f"{int(n):06d}.hair" for n in strands.frames_numbered()]
    return files


def write_result(strands: Strands, capture: Capture, out: str | Path, config: Config,
                 progress: bool = False) -> Path:
    """The result folder: the formats of run.formats, previews, config.toml, report.json
    (last, so a folder with a report is complete). Skipped when an identical one is there."""
    import json
    from .export import parse_frames
    from .preview import write_previews
    from .strands import FORMATS
    out = Path(out)
    fm = tuple(f.strip() for f in config.run.formats.split(",") if f.strip())
    bad = [f for f in fm if f not in FORMATS]
    if bad:
        raise ValueError(f"run.formats: unknown format {bad[0]!r} (known: {', '.join(FORMATS)})")
    stamp = outputs_stamp(strands.report.get("stage_hashes") or {}, config)
    strands.report["outputs_hash"] = stamp
    rp = out / "report.json"
    if rp.is_file() and all(p.is_file() for p in output_files(out, strands, config)):
        try:
            if json.loads(rp.read_text()).get("outputs_hash") == stamp:
                return out
        except ValueError:
            pass
    t0 = time.perf_counter()
    strands.save(out, formats=fm, report=False, scalp=capture.scalp)
    config.save(out / "config.toml")
    written = {"formats": time.perf_counter() - t0}
    if config.run.previews and len(strands):
        t0 = time.perf_counter()
        F = strands.n_frames
        frames = parse_frames(config.run.preview_frames, F) if config.run.preview_frames \
            else None
        cams = parse_frames(config.run.preview_cameras, capture.n_cameras, "cameras") \
            if config.run.preview_cameras else None
        write_previews(strands, capture, out / "previews", frames, cams, config.run.animation,
                       progress)
        written["previews"] = time.perf_counter() - t0
    strands.report["output_seconds"] = written  # beside "seconds", the stages' compute
    strands.save(out, formats=(), report=True)
    return out
