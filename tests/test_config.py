"""Configuration: defaults from the paper, TOML round trip, overrides, clear errors."""

from __future__ import annotations

import pytest

from hairocl.config import Config, ConfigError
from devices import DEVICE


def test_paper_defaults():
    c = Config()
    assert c.growth.segment_length == pytest.approx(0.8e-3)
    assert c.growth.r0 == pytest.approx(20e-3)
    # the one departure here (issue 14, docs/DECISIONS.md "A Gabor bank"): the paper's
    # first-derivative filters answer a strand's edges, which at VGA are far under a pixel;
    # an even Gabor of period 4 and 8 px, its scales' curves summed, reads the locks'
    # texture and cut the orientation error on every third-party capture measured
    o = c.orientation
    assert (o.filter, o.wavelengths, o.elongation, o.scales, o.radius_sigmas) == \
        ("gabor", [4.0, 8.0], 2.0, "sum", 4.0)
    assert c.growth.distance == "chord" and c.growth.stop == "paper"
    # directions over the whole sphere: 10,000 gave 3,414 roots on the paper rig, nearer the
    # paper's 5,000 grown fibres than 5,000 directions (1,689 roots) were; 20,000 (issue 14,
    # docs/DECISIONS.md "More roots"): recall rose on every groom measured, precision held
    assert c.roots.count == 20000
    # E_B's ramps weighed apart (docs/DECISIONS.md "E_B^H weighed apart from E_B^S"): the
    # paper has one weight; the scalp ramp's is 5 and 1.5 mm wide, the hull ramp's stays 3
    assert c.growth.alpha4 == pytest.approx(3.0) and c.growth.a2 == pytest.approx(3e-3)
    assert c.growth.alpha4 * c.growth.scalp_weight == pytest.approx(5.0)
    assert c.growth.b2 == pytest.approx(1.5e-3)
    # Eq. 2 with a prior that hair runs along the hull (docs/DECISIONS.md "A prior on Eq. 2"):
    # 0 is the paper's observer
    assert c.growth.tangent_prior == pytest.approx(0.1)
    assert c.growth.tangent_views == 0       # off: measured, not yet a default (DECISIONS)
    assert c.growth.hair_stop_window == 1.6e-3   # two failed votes in a row (DECISIONS)
    assert c.growth.seed_spacing == 0.004   # seeds on seen hair (DECISIONS)
    assert c.growth.seed_pixel == 0.0        # ... from every view that sees them (DECISIONS,
                                             # "Seeds from coarse views")
    # ... drawn 0.5-9 mm inside the hull, the best of each cube, hair in every view that
    # sees it on the labels as keyed (DECISIONS, "Seeds on seen hair")
    assert (c.growth.seed_depth, c.growth.seed_pick, c.growth.seed_cell_share) == (9e-3, "best", 0.0)
    assert (c.growth.seed_hair_share, c.growth.seed_hair_reach) == (1.0, 0.0)
    # a whole head's scalp region (docs/DECISIONS.md "Roots behind and beside the face"):
    # 100° from up beside the face, 120° behind it; no roots within 20° of the face
    r = c.roots
    assert (r.scalp_polar_max, r.scalp_polar_back, r.face_exclusion) == (100.0, 120.0, 20.0)
    # below that cap, roots where the hull is at most 1.2x as thick as over the cap
    # (docs/DECISIONS.md "Where the hairline lies"); 0 is the cap alone
    assert r.beyond_cap == pytest.approx(1.2)
    # a candidate root is hair when hair lies within 2 mm of its projection, as the growth's
    # hair-label test reads a tip (docs/DECISIONS.md, "Roots of sparse hair"); 0: the pixel
    assert r.hair_reach == pytest.approx(2e-3)
    # stubs the hair-label test ended are dropped (docs/DECISIONS.md "Stubs the hair-label
    # test ended"): 10 mm, the issue's stub length; 0 keeps them as the paper would
    assert c.noise.label_stub == pytest.approx(10e-3) and c.noise.tip_trim == 0.0
    # the hair-label vote keeps a tip two of five seeing cameras call hair (docs/DECISIONS.md,
    # "The hair-label vote"); a majority (0.5) was the rule before
    assert c.growth.hair_stop == pytest.approx(0.4)
    # the unobserved stop fires at 90% unobserved over its window (80% before; same section)
    assert c.growth.unobserved_stop == pytest.approx(0.9)
    # a camera votes hair when hair lies within 2 mm of the tip's projection (docs/
    # DECISIONS.md, "Thin hair and the hair-label test"); 0 reads the pixel itself
    assert c.growth.hair_stop_reach == pytest.approx(2e-3)
    # E_B^H's lift shrinks over roots whose hull is under 20 mm deep (docs/DECISIONS.md,
    # "How far a hair rises: the lift follows the layer"); 0 gives b2 at every root
    assert c.growth.lift_depth == pytest.approx(20e-3)
    # a tip over 3 mm inside the hull looks back 200 mm before the unobserved stop (30 mm
    # until the first stop of 2026-12-22: docs/DECISIONS.md, "A deep layer hides hair for
    # longer"), and a hair that stop ends is cut back to its last point seen in half the
    # frames (docs/DECISIONS.md, "Hair the cameras lose inside the layer"); 0 and 0: the
    # 10 mm window everywhere, uncut
    g = c.growth
    assert (g.unobserved_deep_length, g.unobserved_deep_depth) == pytest.approx((0.2, 3e-3))
    assert g.unobserved_cut == pytest.approx(0.5)


def test_toml_round_trip(tmp_path):
    c = Config().with_overrides(["growth.alpha3=0.05", "orientation.angles=32",
                                 "growth.distance=paper", "orientation.wavelengths=[1.5, 3]"])
    p = tmp_path / "config.toml"
    c.save(p)
    d = Config.load(p)
    assert d == c
    assert d.growth.alpha3 == 0.05 and d.orientation.angles == 32
    assert d.orientation.wavelengths == [1.5, 3.0]
    assert "# [m] Ls" in p.read_text()


def test_errors_name_the_problem(tmp_path):
    with pytest.raises(ConfigError, match=r"\[growth\] has no parameter 'alpha9'"):
        Config().with_overrides(["growth.alpha9=1"])
    with pytest.raises(ConfigError, match="unknown section"):
        Config.from_dict({"grow": {}})
    with pytest.raises(ConfigError, match="expected int"):
        Config().with_overrides(["orientation.angles=2.5"])
    bad = tmp_path / "bad.toml"
    bad.write_text("[growth\nalpha1 = ")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        Config.load(bad)


# issue 15: every parameter is checked when the config loads, before any stage runs
BAD = {
    "growth.alpha1=-1": "growth.alpha1 = -1.0: must be at least 0",
    "growth.segment_length=1e-6": "growth.segment_length = 1e-06: must be at least 0.0001",
    "growth.max_iterations=-3": "must be at least 1",
    "roots.count=0": "roots.count = 0: must be at least 1",
    "roots.count=2e8": "roots.count = 200000000: must be at most",
    "volume.voxel_size=0": "volume.voxel_size = 0.0: must be above 0",
    "orientation.wavelengths=[]": "must not be empty",
    "orientation.wavelengths=[2, -1]": "must be above 0",
    "orientation.angles=200000": "must be at most 720",
    "growth.r0=nan": "must be a finite number",
    "growth.alpha3=inf": "must be a finite number",
    "run.animation=avi": "expected one of mp4, gif, none",
    "run.formats=data,exr": "unknown format 'exr'",
    "run.preview_cameras=cam99": "expected camera indices",
    "run.preview_frames=3-1": "not a range of frame indices",
    "growth.distance=l1": "expected one of chord, paper",
    "growth.a2=0": "must be above 0",
    "growth.a1=0.004": "growth.a2 = 0.003 must be above growth.a1",
    "run.previews=1": "not true or false",
}


@pytest.mark.parametrize("override", sorted(BAD))
def test_bad_values_refused_when_loaded(override, tmp_path):
    with pytest.raises(ConfigError, match=BAD[override].replace("(", r"\(").replace("[", r"\[")):
        Config().with_overrides([override])
    # the same through a config file, which names itself
    sec, _, kv = override.partition(".")
    key, _, value = kv.partition("=")
    p = tmp_path / "c.toml"
    text = value if value[:1] in "[-0123456789" or value in ("nan", "inf") else f'"{value}"'
    if key == "previews":
        text = "1"
    p.write_text(f"[{sec}]\n{key} = {text}\n")
    with pytest.raises(ConfigError, match=str(p)):
        Config.load(p)


def test_every_number_declares_its_range():
    """A number without a declared range (lo, gt or hi) must be one whose whole line is
    meaningful (a sentinel: a negative noise threshold means 'choose one')."""
    import dataclasses
    from hairocl.config import SECTIONS
    free = {"noise.threshold", "run.checkpoint_seconds"}
    for sec, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            m = f.metadata
            if isinstance(f.default, bool) or f.default is dataclasses.MISSING:
                continue
            name = f"{sec}.{f.name}"
            if isinstance(f.default, (int, float)) and name not in free:
                assert any(m.get(k) is not None for k in ("lo", "gt", "hi")), name
            if isinstance(f.default, str):
                assert m.get("choices") or m.get("check"), name
    Config().validate()     # the defaults pass their own declarations


def test_validate_sees_python_built_configs():
    c = Config()
    c.growth.alpha1 = float("nan")
    with pytest.raises(ConfigError, match="growth.alpha1 = nan"):
        c.validate()
    c = Config()
    c.roots.count = "many"
    with pytest.raises(ConfigError, match="expected a number"):
        c.validate()


def test_quoted_strings_from_the_shell():
    c = Config().with_overrides(["growth.distance='paper'", 'run.animation="gif"'])
    assert c.growth.distance == "paper" and c.run.animation == "gif"


def test_capture_indices_checked_before_any_stage(small_capture_dir, tmp_path):
    """run.preview_cameras names cameras (not frames), and is checked against the capture
    before a stage runs: nothing is written to OUT."""
    import hairocl
    cap = hairocl.load_capture(small_capture_dir)
    out = tmp_path / "out"
    cfg = Config().with_overrides([f"run.preview_cameras={cap.n_cameras + 5}"])
    with pytest.raises(ConfigError, match=r"run.preview_cameras: cameras .* there are cameras"):
        hairocl.reconstruct(cap, cfg, DEVICE, progress=False, out=out)
    assert not out.exists()
    cfg = Config().with_overrides([f"run.preview_frames=0,{cap.n_frames}"])
    with pytest.raises(ConfigError, match="the strands have frames"):
        hairocl.reconstruct(cap, cfg, DEVICE, progress=False, out=out)


def test_sizes_the_machine_cannot_hold_are_refused_up_front(small_capture_dir, tmp_path):
    """A voxel size that needs more memory than the machine has is refused with the
    estimate, before any stage runs (issue 15: a NumPy MemoryError minutes in before)."""
    import time
    import hairocl
    cap = hairocl.load_capture(small_capture_dir)
    out = tmp_path / "out"
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=r"volume stage needs up to .* PiB .*voxel_size = 1e-05"
                                          r".*this machine has"):
        hairocl.reconstruct(cap, Config().with_overrides(["volume.voxel_size=1e-5"]),
                            DEVICE, progress=False, out=out)
    assert time.perf_counter() - t0 < 5 and not out.exists()
    with pytest.raises(ConfigError, match=r"growth stage .*roots.count = 10000000"):
        hairocl.reconstruct(cap, Config().with_overrides(["roots.count=1e7"]), DEVICE,
                            progress=False)
    # and the estimate of a run that fits is not refused (the defaults on the small preset)
    from hairocl.memory import check_fits, needs, physical_memory
    check_fits(cap, Config())
    assert all(0 < n < physical_memory() for n, _ in needs(cap, Config()).values())
    # seeds on seen hair keep one more copy of the growth (hairocl.seeds.seeded_hairs)
    off = needs(cap, Config().with_overrides(["growth.seed_spacing=0"]))["growth"][0]
    assert needs(cap, Config())["growth"][0] == pytest.approx(off * 4 / 3, rel=1e-6)


def test_no_signal_fails_with_its_reason(capture_copy):
    """Flat images under their hair masks carry no strand direction: the run fails with that
    reason after the maps, not 3,000 stubs, F1 0 and no warning (issue 15)."""
    import cv2
    import numpy as np
    import hairocl
    from hairocl.errors import CaptureError
    for png in (capture_copy / "images").rglob("*.png"):
        img = cv2.imread(str(png))
        cv2.imwrite(str(png), np.full_like(img, (40, 160, 30)))
    cap = hairocl.load_capture(capture_copy)
    with pytest.raises(CaptureError, match="no orientation signal"):
        hairocl.reconstruct(cap, Config(), DEVICE, progress=False)
