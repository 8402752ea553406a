"""The result folder opened the way an artist's tools open it: USD's own validators (pxr is
a dependency), and Blender (bpy, where installed) importing strands.usdc and strands.ply.

Blender as a module pins its own NumPy, so it usually lives in an environment of its own:
HAIROCL_BPY_PYTHON names that interpreter; else bpy is tried in this one; else the
Blender test is skipped.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import hairocl
from devices import DEVICE

# growth.seed_spacing=0: at a few hundred roots most of the small preset's hair is no root's, and
# seeds would grow most hairs and most of the time (they are tested in test_seeds.py and
# test_reconstruct.py)
SETTINGS = ["roots.count=300", "growth.max_length=0.05", "run.previews=false",
            "growth.seed_spacing=0"]


@pytest.fixture(scope="module")
def result(small_capture_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("clients") / "out"
    cap = hairocl.load_capture(small_capture_dir)
    s = hairocl.reconstruct(cap, hairocl.Config().with_overrides(SETTINGS), DEVICE,
                            progress=False, out=out)
    return cap, s, out


def test_usd_passes_every_usd_validator(result):
    from pxr import Usd
    UsdValidation = pytest.importorskip("pxr.UsdValidation")
    _, s, out = result
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    assert len(validators) > 10
    errors = UsdValidation.ValidationContext(validators).Validate(
        Usd.Stage.Open(str(out / "strands.usdc")))
    assert not errors, [e.GetMessage() for e in errors]


BLENDER_SCRIPT = r"""
import json, sys
import bpy
usd, ply, fps = sys.argv[-3], sys.argv[-2], float(sys.argv[-1])
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.context.scene.render.fps = int(round(fps))
bpy.ops.wm.usd_import(filepath=usd)
out = {"objects": {o.name: o.type for o in bpy.data.objects}}
curves = [o for o in bpy.data.objects if o.type == "CURVES"]
if curves:
    c = curves[0].data
    out["curves"] = len(c.curves)
    out["points"] = len(c.points)
    out["first"] = list(c.points[0].position)
meshes = [o for o in bpy.data.objects if o.type == "MESH"]
out["scalp_vertices"] = len(meshes[0].data.vertices) if meshes else 0
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.wm.ply_import(filepath=ply)
m = [o for o in bpy.data.objects if o.type == "MESH"][0].data
out["ply_vertices"] = len(m.vertices)
out["ply_edges"] = len(m.edges)
out["ply_colours"] = len(m.color_attributes)
print("RESULT " + json.dumps(out))
"""


def _blender_python() -> list[str] | None:
    env = os.environ.get("HAIROCL_BPY_PYTHON")
    if env:
        return [env]
    try:
        import bpy  # noqa: F401
    except Exception:
        return None
    return [sys.executable]


def test_blender_imports_the_usd_and_the_ply(result, tmp_path):
    py = _blender_python()
    if py is None:
        pytest.skip("no bpy here (set HAIROCL_BPY_PYTHON to a Python with bpy installed)")
    cap, s, out = result
    script = tmp_path / "open.py"
    script.write_text(BLENDER_SCRIPT)
    r = subprocess.run(py + [str(script), str(out / "strands.usdc"), str(out / "strands.ply"),
                             str(cap.fps)], capture_output=True, text=True, timeout=600)
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")]
    assert r.returncode == 0 and line, r.stderr[-3000:] + r.stdout[-2000:]
    got = json.loads(line[-1][len("RESULT "):])
    assert got["curves"] == len(s), got                         # one Blender curve per hair
    assert got["points"] == int(s.point_count.sum()), got
    first = s.positions[0, 0, 0]
    # Blender's scene is z up, like the capture: the first point lands where it was
    assert np.allclose(got["first"], first, atol=1e-5), (got["first"], first)
    assert got["scalp_vertices"] == len(cap.scalp.vertices), got
    assert got["ply_vertices"] == int(s.point_count.sum()), got
    assert got["ply_edges"] == int((s.point_count - 1).sum()), got
    assert got["ply_colours"] >= 1, got
