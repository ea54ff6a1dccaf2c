"""Calibrated coil systems: MPEM files against mag_manip's known answers, file errors, tables."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import helixopt
from helixopt.core.exceptions import ConfigError
from helixopt.hardware.calibration import DATA_DIR
from helixopt.hardware.coils import EightCoilSystem
from helixopt.hardware.matrix import MeasuredMatrixSystem
from helixopt.hardware.mpem import MPEMSystem
from helixopt.hardware.system import CoilSystem

DATA = Path(__file__).resolve().parent / "data"
KNOWN = json.loads((DATA / "mpem_known_answers.json").read_text())["systems"]
FILES = {
    "OctoMag_Calibration.yaml": DATA_DIR / "OctoMag_Calibration.yaml",
    "Navion_2-1_Calibration_25-05-2022.yaml": DATA_DIR / "Navion_2-1_Calibration_25-05-2022.yaml",
    "synthetic_order3_offset.yaml": DATA / "synthetic_order3_offset.yaml",
}
#: A calibration file carries no limits: the tests give them (the paper's values).
LIMITS = {"max_current": "8 A", "max_field": "30 mT"}


@pytest.mark.parametrize("name", sorted(KNOWN))
def test_matrices_equal_mag_manip_known_answers(name: str) -> None:
    system = CoilSystem.from_file(FILES[name], **LIMITS)
    assert isinstance(system, MPEMSystem) and system.n_coils == KNOWN[name]["n_coils"]
    points = np.array([pt["point_m"] for pt in KNOWN[name]["points"]])
    batch = np.concatenate(
        [system.field_matrix(points), system.gradient_matrix(points)], axis=1
    )  # vectorised over the five points
    for k, pt in enumerate(KNOWN[name]["points"]):
        ref = np.array(pt["actuation_matrix"])
        single = np.vstack(
            [system.field_matrix(pt["point_m"]), system.gradient_matrix(pt["point_m"])]
        )
        for got in (single, batch[k]):
            # 1e-9 relative per entry (entries far below the matrix scale: 1e-9 of that scale)
            np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
        if "offset_field_T" in pt:
            off = np.array(pt["offset_field_T"])
            np.testing.assert_allclose(system.offset_field(pt["point_m"]), off, rtol=1e-9, atol=0)
    assert system.has_offset == ("synthetic" in name)
    if not system.has_offset:
        assert np.all(system.offset_field(points) == 0)


@pytest.mark.parametrize("name", sorted(KNOWN))
def test_mpem_field_is_divergence_and_curl_free(name: str) -> None:
    system = CoilSystem.from_file(FILES[name], **LIMITS)
    rng = np.random.default_rng(3)
    h = 1e-6
    for p in rng.uniform(-8e-3, 8e-3, (4, 3)):
        # central differences of the per-amp field (and of the offset field)
        J = np.stack(
            [
                (system.field_matrix(p + h * e) - system.field_matrix(p - h * e)) / (2 * h)
                for e in np.eye(3)
            ],
            axis=1,
        )  # J[i, j, k] = dB_i/dx_j of coil k
        scale = np.abs(J).max()
        np.testing.assert_allclose(np.trace(J), 0, atol=1e-6 * scale)  # div B = 0
        np.testing.assert_allclose(J - J.transpose(1, 0, 2), 0, atol=1e-6 * scale)  # curl B = 0
        # the analytic Jacobian matches the finite differences
        np.testing.assert_allclose(system.field_jacobian(p), J, atol=1e-6 * scale)
        if system.has_offset:
            Jo = np.stack(
                [
                    (system.offset_field(p + h * e) - system.offset_field(p - h * e)) / (2 * h)
                    for e in np.eye(3)
                ],
                axis=1,
            )
            assert abs(np.trace(Jo)) <= 1e-6 * np.abs(Jo).max()
            np.testing.assert_allclose(Jo, Jo.T, atol=1e-6 * np.abs(Jo).max())


def test_bundled_names_limits_and_keywords() -> None:
    octo = helixopt.CoilSystem.from_file("octomag")
    nav = CoilSystem.from_file("navion")
    assert octo.n_coils == 8 and nav.n_coils == 3
    assert np.all(octo.max_current == 8.0) and nav.max_power == pytest.approx(1500.0)
    low = CoilSystem.from_file("octomag", max_current="6 A", max_power=200.0, failed=[2])
    assert np.all(low.max_current == 6.0) and low.max_power == 200.0 and low.failed == (2,)
    assert np.all(low.field_matrix()[:, 2] == 0)
    with pytest.raises(ConfigError, match="max_curent"):
        CoilSystem.from_file("octomag", max_curent=6.0)
    with pytest.raises(ConfigError, match="not a current|current"):
        CoilSystem.from_file("octomag", max_current="6 mT")
    with pytest.raises(ConfigError, match="not found"):
        CoilSystem.from_file("cardiomag")
    with pytest.raises(ConfigError, match="outside the workspace"):
        octo.field_matrix([0.02, 0.0, 0.0])  # the calibration's box is ±10 mm


def test_limits_file(tmp_path: Path) -> None:
    lim = tmp_path / "lim.toml"
    lim.write_text(
        'max_current = ["5 A", "5 A", "6 A"]\nmax_power = "800 W"\nmax_field = "15 mT"\n'
    )
    nav = CoilSystem.from_file("navion", limits=lim, max_field="18 mT")
    assert nav.max_current.tolist() == [5.0, 5.0, 6.0] and nav.max_power == 800.0
    assert nav.max_field == pytest.approx(18e-3)  # keywords override the file
    lim.write_text('max_power = ["1 W", "2 W"]\n')
    with pytest.raises(ConfigError, match="single value"):
        CoilSystem.from_file("navion", limits=lim)


def _edit(tmp_path: Path, old: str, new: str, count: int = 1) -> Path:
    text = FILES["Navion_2-1_Calibration_25-05-2022.yaml"].read_text()
    assert old in text
    out = tmp_path / "cal.yaml"
    out.write_text(text.replace(old, new, count))
    return out


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ("  - Coil_2\n", "  - Coil_2\n  - Coil_3\n", r"Coil_3: expected an entry for coil"),
        (
            "    Source_Position:\n      - 0.003489882091325934\n",
            "    Source_Pos:\n      - 0.003489882091325934\n",
            r"Coil_0.Src_0.Source_Position: expected 3 numbers",
        ),
        (
            "    B_Coeff:\n      - 0.0007771057508049871\n",
            "    B_Coeff: 0.0007771057508049871\n",
            r"Coil_0.Src_0.B_Coeff: expected a non-empty list",
        ),
        ("- 0.0007771057508049871", "- .nan", r"B_Coeff\[0\]: expected a finite number"),
        (
            "    A_Coeff: ~\n    B_Coeff:\n      - 0.0007771057508049871\n",
            "    A_Coeff: [1.0]\n    B_Coeff:\n      - 0.0007771057508049871\n",
            "exactly one of B_Coeff and A_Coeff",
        ),
        (
            "    - Src_2\n",
            "    - Src_2\n    - Src_9\n",
            r"Coil_0.Src_9: expected an entry for source",
        ),
        ("Coil_List:", "Coil_Lst:", r"Coil_List: expected a list of coil names"),
    ],
)
def test_malformed_mpem_files_name_the_key(tmp_path: Path, old: str, new: str, match: str) -> None:
    path = _edit(tmp_path, old, new)
    with pytest.raises(ConfigError, match=match) as err:
        CoilSystem.from_file(path)
    assert "cal.yaml" in str(err.value)


def test_keys_in_any_order_and_offset_optional(tmp_path: Path) -> None:
    import yaml

    doc = yaml.safe_load(FILES["synthetic_order3_offset.yaml"].read_text())
    shuffled = {k: doc[k] for k in reversed(list(doc))}
    shuffled["Coil_List"] = [c for c in doc["Coil_List"] if c != "Offset"]
    del shuffled["Offset"]
    path = tmp_path / "no_offset.yaml"
    path.write_text(yaml.safe_dump(shuffled, sort_keys=False))
    a = CoilSystem.from_file(FILES["synthetic_order3_offset.yaml"], **LIMITS)
    b = CoilSystem.from_file(path, **LIMITS)
    assert a.has_offset and not b.has_offset
    np.testing.assert_array_equal(a.field_matrix([1e-3, 0, 2e-3]), b.field_matrix([1e-3, 0, 2e-3]))
    cur = np.linspace(-2, 2, 8)
    np.testing.assert_allclose(
        a.field(cur, [1e-3, 0, 2e-3]) - b.field(cur, [1e-3, 0, 2e-3]),
        a.offset_field([1e-3, 0, 2e-3]),
    )


@pytest.mark.parametrize("maker", ["octomag", "synthetic", "eight", "matrix"])
def test_to_dict_round_trip_is_json_and_exact(maker: str, tmp_path: Path) -> None:
    if maker == "octomag":
        s: CoilSystem = CoilSystem.from_file("octomag", failed=[1], max_power=300.0)
    elif maker == "synthetic":
        s = CoilSystem.from_file(FILES["synthetic_order3_offset.yaml"], **LIMITS)
    elif maker == "eight":
        s = EightCoilSystem(max_current=7.0).perturbed(3)
    else:
        s = _table_system(tmp_path)
    back = CoilSystem.from_dict(json.loads(json.dumps(s.to_dict())))
    assert type(back) is type(s) and back.failed == s.failed and back.max_power == s.max_power
    p = np.array([2e-3, -1e-3, 1e-3])
    np.testing.assert_array_equal(back.field_matrix(p), s.field_matrix(p))
    np.testing.assert_array_equal(back.gradient_matrix(p), s.gradient_matrix(p))
    np.testing.assert_array_equal(back.offset_field(p), s.offset_field(p))


def _table_system(tmp_path: Path, *, gradients: bool = False, suffix: str = ".csv") -> CoilSystem:
    """A measured-matrix table sampled from the OctoMag calibration on a 7x7x7 grid."""
    octo = CoilSystem.from_file("octomag")
    g = np.linspace(-10e-3, 10e-3, 7)
    pts = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T
    G = octo.field_matrix(pts)
    cols = {"x_m": pts[:, 0], "y_m": pts[:, 1], "z_m": pts[:, 2]}
    for k in range(8):
        for i, ax in enumerate("xyz"):
            cols[f"g{ax}{k}_T_per_A"] = G[:, i, k]
    if gradients:
        Gg = octo.gradient_matrix(pts)
        for k in range(8):
            for r, nm in enumerate(("dbxdx", "dbxdy", "dbxdz", "dbydy", "dbydz")):
                cols[f"{nm}{k}_T_per_m_per_A"] = Gg[:, r, k]
    from helixopt.core.datafiles import write_table

    path = tmp_path / f"table{suffix}"
    write_table(path, cols)
    return CoilSystem.from_file(path, max_current=8.0, max_field="30 mT")


@pytest.mark.parametrize(("gradients", "suffix"), [(False, ".csv"), (True, ".npz")])
def test_measured_table_interpolates_smoothly_and_refuses_outside(
    tmp_path: Path, gradients: bool, suffix: str
) -> None:
    octo = CoilSystem.from_file("octomag")
    tab = _table_system(tmp_path, gradients=gradients, suffix=suffix)
    assert isinstance(tab, MeasuredMatrixSystem) and tab.n_coils == 8
    rng = np.random.default_rng(1)
    p = rng.uniform(-5e-3, 5e-3, (50, 3))  # between the grid points, away from the sources
    G_ref = octo.field_matrix(p)
    err = np.abs(tab.field_matrix(p) - G_ref).max() / np.abs(G_ref).max()
    assert err < 5e-3  # cubic RBF on a 3.3 mm grid of a field with sources 12 mm away
    Gg_ref = octo.gradient_matrix(p)
    gerr = np.abs(tab.gradient_matrix(p) - Gg_ref).max() / np.abs(Gg_ref).max()
    assert gerr < 5e-2  # gradients vary as 1/r^4: the grid resolves them less well
    with pytest.raises(ConfigError, match="outside the workspace.*hull"):
        tab.field_matrix([0.0, 0.0, 0.012])


def test_eight_coil_system_is_a_coil_system_with_unchanged_numbers() -> None:
    s = EightCoilSystem()
    assert isinstance(s, CoilSystem) and s.n_coils == 8 and not s.has_offset
    assert np.linalg.cond(s.field_matrix()) == pytest.approx(1.328, abs=1e-3)
    assert isinstance(s.perturbed(1), EightCoilSystem)
    octo = CoilSystem.from_file("octomag")
    true = octo.perturbed(4)
    d = np.abs(true.field_matrix() - octo.field_matrix()).max() / np.abs(octo.field_matrix()).max()
    assert 1e-3 < d < 0.5 and np.all(true.max_current == octo.max_current)
