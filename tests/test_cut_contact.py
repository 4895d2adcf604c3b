"""The knife-material contact model: each effect pinned (no SAPIEN needed)."""

from dataclasses import replace

import pytest

from dlrobo.errors import BadInputError
from dlrobo_sapien.cutting import CuttingContact, load_library

MATERIALS, KNIVES = load_library()
MASS = 2.06


def contact(material="potato", knife="paring", **kw):
    return CuttingContact(MATERIALS[material], KNIVES[knife], MASS, **kw)


def test_library_has_the_thesis_materials_and_knives():
    assert len(MATERIALS) >= 20
    for name in (
        "butter",
        "tofu",
        "banana",
        "lemon",
        "lime",
        "potato",
        "carrot_thick",
        "carrot_thin",
        "apple",
        "cheddar",
    ):
        assert name in MATERIALS
    assert set(KNIVES) == {"paring", "sharp_paring", "kitchen", "chef_wedge", "serrated_steak"}


def test_deformation_comes_before_fracture():
    c = contact()
    h = c.material.height_m
    fx, fz, _ = c.force(0.0, h - 0.0002, 0.0, 0.0, 0.0, 0.0)  # 0.2 mm into the item
    assert c.depth == 0.0 and fz > 0  # the item pushes back elastically, no crack yet
    c.force(0.0, h - 0.01, 0.0, 0.0, 0.0, 0.0)  # 1 cm: far beyond the fracture threshold
    assert 0.0 < c.depth < 0.01


def _cut_to(c, depth):
    c.depth = depth
    return c.material.height_m - depth  # edge at the crack front


def test_static_friction_holds_below_the_break_away_force_and_slips_above():
    c = contact()
    z = _cut_to(c, 0.02)
    limit = c.static_limit(0.0, z)
    assert limit > 1.0
    fx, fz, stuck = c.force(0.0, z, 0.0, 0.0, 0.9 * limit, 0.0)
    assert stuck and abs(fx + 0.9 * limit) < 1e-9  # friction balances the push exactly
    fx, _, stuck = c.force(0.0, z, 0.0, 0.0, 1.1 * limit, 0.0)
    assert not stuck and abs(fx) < 1.1 * limit  # kinetic friction is lower: it slips


def test_static_friction_grows_with_the_enclosed_depth():
    shallow, deep = contact(), contact()
    z1, z2 = _cut_to(shallow, 0.005), _cut_to(deep, 0.03)
    assert deep.static_limit(0.0, z2) > 3 * shallow.static_limit(0.0, z1)


def test_kinetic_friction_is_below_static():
    c = contact()
    z = _cut_to(c, 0.02)
    fx, _, stuck = c.force(0.0, z, 0.05, 0.0, 0.0, 0.0)  # sliding along X
    assert not stuck and 0 < -fx < c.static_limit(0.0, z)


def test_sawing_lowers_the_downward_force_needed():
    c = contact()
    length = c.engaged_length(0.0, 0.02)
    push = c.fracture_force(length, vx=0.0, vz=-0.01)
    saw = c.fracture_force(length, vx=0.08, vz=-0.01)
    assert saw < 0.6 * push


def test_the_skin_resists_more_than_the_flesh():
    c = contact("lemon")
    length = c.engaged_length(0.0, c.material.height_m / 2)
    c.depth = 0.001
    skin = c.fracture_force(length, 0.0, -0.01)
    c.depth = c.material.height_m / 2
    flesh = c.fracture_force(length, 0.0, -0.01)
    assert skin > 2 * flesh


def test_the_apple_core_is_harder_and_a_thick_carrot_needs_more_force_than_a_thin_one():
    apple = contact("apple")
    length = 0.05
    apple.depth = 0.5 * apple.material.height_m
    core = apple.fracture_force(length, 0, -0.01)
    apple.depth = 0.2 * apple.material.height_m
    assert core > 1.5 * apple.fracture_force(length, 0, -0.01)
    thick, thin = contact("carrot_thick"), contact("carrot_thin")
    f_thick = thick.fracture_force(thick.engaged_length(0, thick.material.height_m / 2), 0, -0.01)
    f_thin = thin.fracture_force(thin.engaged_length(0, thin.material.height_m / 2), 0, -0.01)
    assert f_thick > 1.5 * f_thin


def test_cold_potatoes_are_tougher_than_warm_ones():
    cold, warm = contact(temperature_c=4.0), contact(temperature_c=45.0)
    assert cold.fracture_force(0.05, 0, -0.01) > 1.5 * warm.fracture_force(0.05, 0, -0.01)


def test_knives_differ_sharpness_wedge_and_serration():
    base, sharp = contact(), contact(knife="sharp_paring")
    assert sharp.fracture_force(0.05, 0, -0.01) < base.fracture_force(0.05, 0, -0.01)
    wedge = contact(knife="chef_wedge")
    z1, z2 = _cut_to(base, 0.03), _cut_to(wedge, 0.03)
    # per metre of engaged blade, the wedge's spread faces press harder
    assert wedge._normal(0, z2) / wedge.engaged_length(0, 0.015) > base._normal(0, z1) / base.engaged_length(0, 0.015)
    serrated = contact(knife="serrated_steak")
    z = _cut_to(serrated, 0.02)
    f1, _, _ = serrated.force(0.001, z + 0.001, 0.05, 0.0, 0.0, 0.0)
    f2, _, _ = serrated.force(0.003, z + 0.001, 0.05, 0.0, 0.0, 0.0)
    assert abs(f1 - f2) > 0.5  # the teeth make the sawing force ripple


def test_the_board_stops_the_knife_and_ends_the_cut():
    c = contact("tofu")
    _, fz, _ = c.force(0.0, -0.002, 0.0, -0.05, 0.0, 0.0)
    assert fz > 20 and c.cut_through


def test_user_materials_file_adds_and_bad_files_are_clear_errors(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text(
        "[material.jelly]\nheight_m = 0.03\nwidth_m = 0.05\ntoughness_n_per_m = 10\nstiffness_n_per_m2 = 1e3\n"
        "grip_pa = 100\nmu_static = 0.2\nmu_kinetic = 0.1\n"
    )
    materials, _ = load_library(good)
    assert "jelly" in materials and "potato" in materials
    cases = {
        "missing": "[material.x]\nheight_m = 0.03\n",
        "impossible": (good.read_text().replace("jelly", "y").replace("height_m = 0.03", "height_m = -1")),
        "friction": good.read_text().replace("mu_kinetic = 0.1", "mu_kinetic = 0.5"),
        "not toml": "[material.x\n",
        "unknown key": good.read_text() + "colour = 3\n",
        "bad layer": good.read_text() + "layers = [{ from = 0.5, to = 0.2 }]\n",
    }
    for label, text in cases.items():
        path = tmp_path / f"{label.replace(' ', '_')}.toml"
        path.write_text(text)
        with pytest.raises(BadInputError):
            load_library(path)
    with pytest.raises(BadInputError, match="does not exist"):
        load_library(tmp_path / "absent.toml")


def test_varied_scales_size_and_toughness():
    m = MATERIALS["potato"]
    v = m.varied(1.1, 1.2)
    assert v.height_m == pytest.approx(1.1 * m.height_m) and v.toughness_n_per_m == pytest.approx(
        1.2 * m.toughness_n_per_m
    )
    assert replace(m) == m
