"""The controller bundle: round trip, equivalence with the in-memory controller, bad bundles."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from helixopt.control.controllers import D2OIC
from helixopt.control.paths import ReferencePath
from helixopt.core.exceptions import ConfigError
from helixopt.hardware.coils import EightCoilSystem
from helixopt.hardware.robot import TS
from helixopt.runtime.bundle import Bundle, load_bundle
from helixopt.runtime.feedforward import KernelDirectionMap
from helixopt.runtime.runtime import Runtime, RuntimeConfig
from helixopt.sim.loop import LoopConfig, simulate
from helixopt.sim.plant import Plant

DT = 0.01


def test_feedforward_equals_the_fitted_model(inverse_map):
    k = KernelDirectionMap.from_model(inverse_map)
    a = np.linspace(-np.pi, np.pi, 721)
    np.testing.assert_allclose(k.predict(a), inverse_map.predict(a), rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        k.predict_vector(a), inverse_map.predict_vector(a), rtol=0, atol=1e-12
    )


def test_write_load_write_is_byte_identical_but_the_timestamp(bundle, tmp_path):
    bundle.write(tmp_path / "a")
    loaded = load_bundle(tmp_path / "a")
    loaded.write(tmp_path / "b")
    assert (tmp_path / "a/arrays.npz").read_bytes() == (tmp_path / "b/arrays.npz").read_bytes()
    ma = (tmp_path / "a/manifest.json").read_text()
    mb = (tmp_path / "b/manifest.json").read_text()
    assert ma == mb  # loaded manifests keep their timestamp: the whole file is equal
    again = Bundle.from_design(
        robot=TS,
        coils=loaded.coils(),
        config=loaded.config(),
        feedforward=loaded.feedforward(),
        feedback=loaded.controller().linear,
        vrft={"theta": loaded.manifest["feedback"]["theta"],
              "basis": loaded.manifest["feedback"]["basis"]},
        certificate=loaded.manifest["certificate"],
        provenance={"card": loaded.manifest["provenance"]["card"],
                    "data_files": loaded.manifest["provenance"]["data_files"]},
    )  # fmt: skip
    again.write(tmp_path / "c")
    mc = json.loads((tmp_path / "c/manifest.json").read_text())
    mc.pop("created_utc")
    m0 = json.loads(ma)
    m0.pop("created_utc")
    assert mc == m0
    assert (tmp_path / "c/arrays.npz").read_bytes() == (tmp_path / "a/arrays.npz").read_bytes()
    assert not list(tmp_path.glob(".*partial"))


def test_loaded_bundle_gives_the_in_memory_currents_on_a_recorded_run(
    bundle, inverse_map, feedback_tf, tmp_path
):
    cfg = LoopConfig(speed=38.5e-6)
    path = ReferencePath([[0.0, 0.0], [120e-6, 0.0]])
    in_memory = D2OIC(inverse_map, feedback_tf, dt=DT, feedback_limit=1.2)
    rec = simulate(Plant("TS", "bench", seed=3), in_memory, 4.0, path=path, config=cfg)
    frames = rec.meas_status > 0
    assert frames.sum() > 50
    bundle.write(tmp_path / "b")
    runtimes = [
        Runtime(EightCoilSystem(), in_memory, cfg.runtime_config(TS)),
        Runtime.load(tmp_path / "b"),
    ]
    worst = 0.0
    for rt in runtimes:
        rt.follow_path(path, robot_length=TS.length)
    for i in range(rec.n):
        pos = (rec.meas_x[i], rec.meas_y[i]) if frames[i] else None
        a, b = (rt.step(rec.t[i], pos) for rt in runtimes)
        worst = max(worst, float(np.max(np.abs(a.currents - b.currents))))
        assert a.command_angle == pytest.approx(rec.command_angle[i], abs=1e-12)
    assert worst <= 1e-12
    # and the replay reproduces the recorded run itself
    np.testing.assert_allclose(
        runtimes[1].log_columns()["i0_A"], rec.currents[:, 0], rtol=0, atol=1e-12
    )


def test_follow_path_defaults_to_the_bundles_robot(bundle, tmp_path):
    bundle.write(tmp_path / "b")
    path = [[0.0, 0.0], [120e-6, 0.0]]
    a, b = Runtime.load(tmp_path / "b"), Runtime.load(tmp_path / "b")
    a.follow_path(path)  # the bundle records its robot's length
    b.follow_path(path, robot_length=bundle.robot_length)
    for i in range(30):
        pos = (1e-6 * i, 0.2e-6) if i % 3 == 0 else None
        np.testing.assert_array_equal(
            a.step(0.01 * i, pos).currents, b.step(0.01 * i, pos).currents
        )
    in_code = Runtime(EightCoilSystem(), bundle.controller(), bundle.config())
    with pytest.raises(ConfigError, match="follow_path needs robot_length"):
        in_code.follow_path(path)


def test_currents_respect_the_limits_and_have_one_row_per_field_sample(bundle):
    coils = EightCoilSystem(max_current=0.5)
    rt = Runtime(coils, bundle.controller(), RuntimeConfig(allocation_policy="scale"))
    rt.follow_heading(0.3)
    out = rt.step(0.0, None)
    assert out.currents.shape == (10, 8)
    assert np.all(np.abs(out.currents) <= 0.5 * (1 + 1e-9))


def test_another_coil_count_is_refused(bundle, tmp_path):
    bundle.write(tmp_path / "b")
    with pytest.raises(ConfigError, match="8 coils but the rig has 6"):
        Runtime.load(tmp_path / "b", n_coils=6)


def _corrupt(tmp_path, bundle, edit):
    folder = bundle.write(tmp_path / "b")
    edit(folder)
    return folder


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda f: (f / "manifest.json").unlink(), "lacks manifest.json"),
        (lambda f: (f / "manifest.json").write_text("{not json"), "not valid JSON"),
        (
            lambda f: (f / "arrays.npz").write_bytes((f / "arrays.npz").read_bytes()[:100]),
            "truncated",
        ),
    ],
)
def test_broken_files_are_refused(bundle, tmp_path, edit, match):
    folder = _corrupt(tmp_path, bundle, edit)
    with pytest.raises(ConfigError, match=match):
        load_bundle(folder)


def _edit_manifest(folder, change):
    m = json.loads((folder / "manifest.json").read_text())
    change(m)
    (folder / "manifest.json").write_text(json.dumps(m))


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda m: m.update(format_version=3), "newer than this helixopt reads"),
        (lambda m: m.update(format_version=1), "re-run `helixopt design"),
        (lambda m: m.update(format="something else"), "format is"),
        (lambda m: m.pop("runtime"), "lacks the key 'runtime'"),
        (lambda m: m["feedforward"].update(gamma="1"), "feedforward.gamma must be"),
        (lambda m: m["feedforward"].update(n_support=3), "ff_support_vectors is float64"),
        (lambda m: m["coil_system"]["limits"]["max_current_A"].pop(), "max_current"),
        (lambda m: m["runtime"].update(field_rate_Hz=150.0), "integer multiple"),
        (lambda m: m["coil_system"].update(kind="Magic"), "unknown coil-system kind"),
    ],
)
def test_malformed_manifests_are_refused(bundle, tmp_path, change, match):
    folder = _corrupt(tmp_path, bundle, lambda f: _edit_manifest(f, change))
    with pytest.raises(ConfigError, match=match):
        Runtime.load(folder)


def test_pickled_arrays_are_never_loaded(bundle, tmp_path):
    import hashlib

    folder = bundle.write(tmp_path / "b")
    good = dict(np.load(folder / "arrays.npz"))
    good["ff_intercept"] = np.array([{"x": 1}, {"y": 2}], dtype=object)
    np.savez(folder / "arrays.npz", **good)
    digest = hashlib.sha256((folder / "arrays.npz").read_bytes()).hexdigest()
    _edit_manifest(folder, lambda m: m.update(arrays_sha256=digest))
    with pytest.raises(ConfigError, match="without pickles"):
        load_bundle(folder)
    assert zipfile.is_zipfile(folder / "arrays.npz")


def test_loading_imports_only_numpy_scipy_daqp(bundle, tmp_path):
    folder = bundle.write(tmp_path / "b")
    code = (
        "import sys, time\n"
        "t = time.perf_counter()\n"
        "from helixopt.runtime import Runtime\n"
        f"rt = Runtime.load({str(folder)!r})\n"
        "rt.follow_heading(0.5)\n"
        "rt.step(0.0, (0.0, 0.0))\n"
        "bad = [m for m in ('cvxpy', 'sklearn', 'cv2', 'matplotlib', 'control', 'pandas')\n"
        "       if m in sys.modules]\n"
        "print(bad, time.perf_counter() - t)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    bad, _seconds = out.stdout.rsplit(" ", 1)
    assert bad == "[]", out.stdout
