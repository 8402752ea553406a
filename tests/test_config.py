"""Configuration: defaults from the paper, TOML round trip, overrides, clear errors."""

from __future__ import annotations

import pytest

from hairocl.config import Config, ConfigError


def test_paper_defaults():
    c = Config()
    assert c.growth.segment_length == pytest.approx(0.8e-3)
    assert c.growth.r0 == pytest.approx(20e-3)
    # the one departure here (issue 14, docs/DECISIONS.md "Orientation filter"): the paper's
    # lambda = 2, 4 read as the across-strand sigma was twice too coarse for strands under a
    # pixel; sigma 1 and 2 of a quadrature pair halved the orientation error
    assert c.orientation.wavelengths == [1.0, 2.0] and c.orientation.filter == "quadrature"
    assert c.growth.distance == "chord" and c.growth.stop == "paper"
    # directions over the whole sphere: 10,000 give 3,414 roots on the paper rig, nearer the
    # paper's 5,000 grown fibres than 5,000 directions (1,689 roots) were
    assert c.roots.count == 10000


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
