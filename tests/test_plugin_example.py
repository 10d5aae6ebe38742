"""The example third-party plugin: installed into a temporary target, found via entry points."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from example_packages import installed_example

from asa_plugin.contracts.records import Batch, Trajectory
from asa_plugin.plugins.registry import get_registry
from asa_plugin.spec.models import SpecError, load_spec

pytestmark = pytest.mark.slow  # installs the example package with pip


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    yield from installed_example(tmp_path_factory, "plugin_example", "asa_plugin_example")


def test_registry_finds_the_plugin_with_its_distribution(installed):
    reg = get_registry().get("detector", "longest_frequent")
    assert (reg.distribution, reg.version) == ("asa-plugin-example", "0.1.0")
    assert reg.plugin == "longest_frequent"
    assert "trie" in get_registry().names("detector")  # built-ins still there


def test_spec_with_the_plugin_detector_validates_and_builds(installed, tmp_path):
    path = tmp_path / "spec.yaml"
    path.write_text(textwrap.dedent("""\
        name: with_plugin
        env: {kind: asa/CoinGatherer-v0}
        adapter: {kind: hippo}
        budget: {iterations: 2}
        detector: {kind: longest_frequent, min_count: 3, max_length: 3, min_f_score: 1.0}
        """))
    spec, _ = load_spec(path)
    detector = get_registry().build("detector", spec.detector)
    assert detector.params.max_length == 3 and detector.params.min_count == 3

    def T(skills):
        return Trajectory.from_arrays(skills, np.zeros((len(skills) + 1, 1)))

    batch = Batch([T([2, 3, 0, 1, 1, 0, 0, 1]), T([2, 3, 1, 0, 0, 1, 1, 0]),
                   T([2, 3, 0, 0, 1, 1, 0, 1]), T([2, 3, 1, 1, 0, 0, 1, 0])], n_skills=4)
    # the trie ranks the rare pair [2, 3] first (f = 9.1); this detector the best triple
    trie = get_registry().build("detector", {"kind": "trie", "min_count": 3, "max_length": 3,
                                             "min_f_score": 1.0})
    assert trie.detect(batch)[0].skills == (2, 3)
    ranked = detector.detect(batch)
    assert [c.skills for c in ranked[:2]] == [(0, 0, 1), (1, 1, 0)]
    assert [len(c.skills) for c in ranked] == sorted((len(c.skills) for c in ranked),
                                                     reverse=True)
    assert {c.skills for c in ranked} == {c.skills for c in trie.detect(batch)}
    path.write_text(path.read_text().replace("min_count: 3", "min_cout: 3"))
    with pytest.raises(SpecError, match=r"unknown field 'min_cout'; did you mean 'min_count'"):
        load_spec(path)


def test_asa_plugins_lists_it(installed):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(installed),
                                                        os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-m", "asa_plugin.cli", "plugins"], env=env,
                         capture_output=True, text=True, check=True).stdout
    [row] = [line for line in out.splitlines() if "longest_frequent" in line]
    assert row.split()[:4] == ["detector", "longest_frequent", "asa-plugin-example", "(0.1.0)"]
