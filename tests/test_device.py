"""Device layer: choice, program cache, KernelBuildError, memory checks; the probe kernel."""

from __future__ import annotations

import pytest

from hairocl import device
from hairocl.device import DeviceMemoryError, KernelBuildError

PROBE_TOL = 1e-5  # float32 rotation of unit-scale points: a few ulp of values near 1


def test_probe_kernel_matches_numpy(runtime):
    assert device.probe(runtime, n=1001, seed=3) < PROBE_TOL


def test_program_built_once_per_options(runtime):
    a = runtime.program("probe", {"PROBE_SCALE": 1.0})
    b = runtime.program("probe", {"PROBE_SCALE": 1.0})
    c = runtime.program("probe", {"PROBE_SCALE": 2.0})
    assert a is b and a is not c
    k1 = runtime.kernel("probe", "probe_rotate", {"PROBE_SCALE": 1.0})
    assert k1 is runtime.kernel("probe", "probe_rotate", {"PROBE_SCALE": 1.0})


def test_runtime_is_cached(runtime):
    assert device.get_runtime(runtime.device) is runtime


def test_missing_define_is_a_build_error(runtime):
    with pytest.raises(KernelBuildError) as ei:
        runtime.program("probe", {})
    msg = str(ei.value)
    assert "stage 'probe'" in msg and "PROBE_SCALE" in msg
    assert runtime.device.name.strip() in msg


def test_broken_kernel_reports_log_and_numbered_source(runtime, tmp_path, monkeypatch):
    kdir = tmp_path / "kernels"
    kdir.mkdir()
    (kdir / "common.h").write_text((device.kernel_dir() / "common.h").read_text())
    (kdir / "broken.cl").write_text(
        "__kernel void broken_go(__global float *a)\n{\n    a[0] = undefined_name;\n}\n")
    monkeypatch.setenv("HAIROCL_KERNELS", str(kdir))
    with pytest.raises(KernelBuildError) as ei:
        runtime.program("broken", {"N": 3})
    msg = str(ei.value)
    assert "stage 'broken'" in msg
    assert "-DN=3" in msg and "-cl-std=CL1.2" in msg
    assert "undefined_name" in msg.split("--- build log ---")[1].split("--- source ---")[0]
    assert "broken.cl:   3|     a[0] = undefined_name;" in msg
    assert "common.h:" in msg


def test_too_much_memory_says_what_fits(runtime):
    too_big = int(runtime.device.global_mem_size) * 2
    with pytest.raises(DeviceMemoryError) as ei:
        runtime.check_alloc(too_big, "test volume")
    msg = str(ei.value)
    assert "test volume" in msg and "MiB per buffer" in msg
    n = runtime.fit_count(1 << 20)
    assert 0 < n * (1 << 20) <= runtime.device.global_mem_size


def test_choice_by_index_name_and_env(monkeypatch):
    rows = device.list_devices()
    assert rows, "PoCL must provide at least one device"
    assert device.choose_device("0").int_ptr == device.choose_device(0).int_ptr
    sub = rows[0].name[:6]
    assert sub.lower() in device.choose_device(sub).name.lower()
    with pytest.raises(LookupError, match="matches no OpenCL device"):
        device.choose_device("no-such-device-xyz")
    with pytest.raises(LookupError, match="out of range"):
        device.choose_device(str(len(rows) + 5))
    monkeypatch.setenv("PYOPENCL_CTX", "0:0")
    assert device.choose_device().int_ptr == device._all_devices()[0].int_ptr  # noqa: SLF001


def test_build_options_are_ordered_and_typed():
    opts = device.build_options({"B": 2, "A": 0.5, "C": True})
    assert opts == ["-cl-std=CL1.2", "-DA=0.5f", "-DB=2", "-DC=1"]
