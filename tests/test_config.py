"""rig.config: the default is the paper's rig; overrides are checked and named."""

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.config import DEFAULT_CONFIG, ConfigError, config_to_json, load_config


def test_default_loads():
    cfg = load_config()
    assert Path(DEFAULT_CONFIG).is_file()
    assert cfg["rig"]["id"] == "virtual"
    assert '"clearance":0.0002' in config_to_json(cfg)


def _disk(cfg, name):
    return next(d for d in cfg["rotor"]["disks"] if d["name"] == name)


def test_paper_tables_in_si():
    cfg = load_config()
    steel = cfg["materials"]["steel"]
    assert (steel["E"], steel["rho"], steel["nu"]) == (210e9, 7900.0, 0.3)  # Table 1
    assert cfg["rotor"]["length"] == 1.058
    assert cfg["stator"]["casing"]["length"] == 1.205
    assert (_disk(cfg, "disk1")["x"], _disk(cfg, "disk2")["x"]) == (0.215, 0.945)
    assert [cfg[f"support{i}"]["x"] for i in (1, 2, 3)] == [0.120, 0.310, 1.020]
    assert [cfg[f"support{i}"]["stiffness"] for i in (1, 2, 3)] == [5e7, 8e7, 5e7]
    casing = cfg["stator"]["casing"]
    assert (casing["r_out"], casing["r_in"]) == (0.120, 0.115)
    d1, d2 = _disk(cfg, "disk1"), _disk(cfg, "disk2")
    assert (d1["mass"], d1["Ip"], d1["Id"]) == (10.0, 0.06, 0.03)
    assert (d2["mass"], d2["Ip"], d2["Id"]) == (8.0, 0.04, 0.02)
    b = cfg["bearing3"]  # Table 2
    assert (b["outer_diameter"], b["inner_diameter"]) == (0.080, 0.040)
    assert (b["outer_raceway_diameter"], b["inner_raceway_diameter"]) == (0.0715, 0.0495)
    assert b["rollers"] == 14 and isinstance(b["rollers"], int)
    assert (b["roller_diameter"], b["roller_length"]) == (0.011, 0.011)
    assert b["profile_coefficient"] == 0.00035
    assert b["pitch_diameter"] == 0.0605
    assert b["contact_stiffness"] == 1.12e11
    assert b["clearance"] == 2e-4
    assert cfg["support3"]["bearing"] == "crb"


def test_design_contract_keys():
    cfg = load_config()
    assert cfg["stator"]["frame3"]["stiffness_scale"] == 1.0
    assert cfg["unbalance"]["disk1"] > 0 and cfg["unbalance"]["disk2"] > 0
    assert cfg["daq"]["sample_rate"] > 0


def test_set_overrides_and_converts_ints():
    cfg = load_config(sets=["bearing3.clearance=1e-4", "support3.stiffness=60000000",
                            "sim.reduction=none", "stator.frame3.stiffness_scale=0.8",
                            "rotor.shaft[1].d_out=0.03", "stator.casing.mount_x=[0, 1]"])
    assert cfg["bearing3"]["clearance"] == 1e-4
    assert cfg["support3"]["stiffness"] == 6e7 and isinstance(cfg["support3"]["stiffness"], float)
    assert cfg["sim"]["reduction"] == "none"
    assert cfg["stator"]["frame3"]["stiffness_scale"] == 0.8
    assert cfg["rotor"]["shaft"][1]["d_out"] == 0.03
    assert cfg["stator"]["casing"]["mount_x"] == [0.0, 1.0]
    assert all(isinstance(x, float) for x in cfg["stator"]["casing"]["mount_x"])
    assert load_config(sets=["rig.name=2025"])["rig"]["name"] == "2025"


@pytest.mark.parametrize("item, key", [
    ("bearing3.clerance=1e-4", "bearing3.clerance"),
    ("nope.x=1", "nope"),
    ("rotor.shaft[9].d_out=0.03", "rotor.shaft[9].d_out"),
    ("bearing3.clearance=abc", "bearing3.clearance"),
    ("bearing3.clearance=true", "bearing3.clearance"),
    ("bearing3.rollers=14.5", "bearing3.rollers"),
    ("bearing3.rollers=0", "bearing3.rollers"),
    ("bearing3.clearance=nan", "bearing3.clearance"),
    ("support3.stiffness=inf", "support3.stiffness"),
    ("support3.stiffness=-5e7", "support3.stiffness"),
    ("bearing3.clearance=-1e-5", "bearing3.clearance"),
    ("sim.reduction=guyan", "sim.reduction"),
    ("stator.model=fem", "stator.model"),
    ("support3.bearing=ball", "support3.bearing"),
    ("support1.bearing=crb", "support1.bearing"),
    ("stator.model=modal", "stator.modal_file"),
    ("stator.frame3.support=support9", "stator.frame3.support"),
    ("stator.frame3.stiffness_scale=0", "stator.frame3.stiffness_scale"),
    ("rotor.shaft[0].material=unobtainium", "rotor.shaft[0].material"),
    ("rotor.shaft[0].d_in=0.05", "rotor.shaft[0].d_in"),
    ("rotor.disks[0].x=2", "rotor.disks[0].x"),
    ("materials.steel.nu=0.5", "materials.steel.nu"),
    ("bearing3.roller_diameter=0.07", "bearing3.roller_diameter"),
    ("damping.f1=500", "damping.f1"),
    ("rotor.shaft=[{x=0, length=1.058, d_out=0.04}]", "rotor.shaft[0].d_in"),
    ("stator.casing.mount_x=[0, nan]", "stator.casing.mount_x[1]"),
    ("support4.stiffness=1e7", "support4.x"),
    ("daq.sample_rate=0", "daq.sample_rate"),
])
def test_bad_set_names_the_key(item, key):
    with pytest.raises(ConfigError) as e:
        load_config(sets=[item])
    message = str(e.value)
    assert key in message and "\n" not in message


@pytest.mark.parametrize("item", ["bearing3.clearance", "=1", "a..b=1", "a b=1"])
def test_malformed_set(item):
    with pytest.raises(ConfigError, match="malformed --set"):
        load_config(sets=[item])


def test_clearance_message():
    with pytest.raises(ConfigError, match=r"^bearing3\.clearance must be >= 0 \(got -1e-05\)$"):
        load_config(sets=["bearing3.clearance=-1e-5"])


def test_user_file_and_new_support(tmp_path):
    f = tmp_path / "rig.toml"
    f.write_text(
        "[bearing3]\nclearance = 1e-4\n"
        "[support4]\nx = 0.6\nstiffness = 2e7\nbearing = 'crb'\n"
        "[bearing4]\nclearance = 0\n"
        "[stator.frame4]\nsupport = 'support4'\nmodal_mass = 1\nstiffness = 1e7\n"
        "[materials.titanium]\nE = 110e9\nrho = 4500\nnu = 0.34\n"
        "[stator.casing]\nmaterial = 'titanium'\nmount_x = [0.0]\n")
    cfg = load_config(f, sets=["support4.stiffness=3e7"])
    assert cfg["bearing3"]["clearance"] == 1e-4
    assert cfg["support4"]["stiffness"] == 3e7
    assert cfg["support4"]["housing_mass"] == cfg["support1"]["housing_mass"]
    assert cfg["bearing4"]["rollers"] == 14 and cfg["bearing4"]["clearance"] == 0.0
    assert cfg["stator"]["frame4"]["stiffness_scale"] == 1.0
    assert cfg["stator"]["frame4"]["modal_mass"] == 1.0
    assert cfg["stator"]["casing"]["mount_x"] == [0.0]


def test_user_file_unknown_key_names_key_and_file(tmp_path):
    f = tmp_path / "rig.toml"
    f.write_text("[bearing3]\nclerance = 1e-4\n")
    with pytest.raises(ConfigError, match=r"unknown key 'bearing3\.clerance' in '.*rig\.toml'"):
        load_config(f)


@pytest.mark.parametrize("text, key", [
    ("[support5]\nstiffness = 1e7\n", "support5.x"),
    ("[stator.frame5]\nmodal_mass = 1.0\n", "stator.frame5.support"),
    ("[materials.alu]\nE = 70e9\n", "materials.alu."),
    ("[support1]\nx = 'left'\n", "support1.x"),
    ("[[rotor.disks]]\nname = 'd'\nx = 0.5\nmass = 1\nIp = 0.1\nId = 0.05\nextra = 1\n",
     "rotor.disks[0].extra"),
    ("[[support4]]\nx = 0.5\n", "support4"),
    ("rotor = 1\n", "rotor"),
])
def test_user_file_errors(tmp_path, text, key):
    f = tmp_path / "rig.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=key.replace(".", r"\.").replace("[", r"\[")):
        load_config(f)


def test_missing_and_invalid_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read .*: no such file"):
        load_config(tmp_path / "absent.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[bearing3\nclearance = 1\n")
    with pytest.raises(ConfigError, match="invalid TOML in .*bad.toml"):
        load_config(bad)


def test_modal_file_relative_to_config(tmp_path):
    (tmp_path / "stator.npz").write_bytes(b"")
    f = tmp_path / "rig.toml"
    f.write_text("[stator]\nmodel = 'modal'\nmodal_file = 'stator.npz'\n")
    cfg = load_config(f)
    assert Path(cfg["stator"]["modal_file"]) == tmp_path / "stator.npz"


_KEYS = ["bearing3.clearance", "bearing3.rollers", "support3.stiffness", "sim.reduction",
         "stator.model", "support3.bearing", "rotor.shaft[1].d_out", "rotor.shaft",
         "stator.casing.mount_x", "stator.frame3.support", "sim.event_function", "rig.id",
         "support4.x", "bearing4.clearance", "materials.ti.E", "rotor", "damping"]
_VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-10**30, max_value=10**30).map(str),
    st.sampled_from(["true", "false", "crb", "none", "'x'", "[]", "[1, 2]", "[[1]]", "{}",
                     "{x=1}", "nan", "-inf", "1e999", "\"\"", "[", "1\nfoo=2", "support1"]),
    st.text(max_size=20),
)


@settings(max_examples=200, deadline=None)
@given(key=st.one_of(st.sampled_from(_KEYS), st.text(max_size=20)), value=_VALUES)
def test_fuzz_set_loads_or_config_error(key, value):
    try:
        cfg = load_config(sets=[f"{key}={value}"])
    except ConfigError as e:
        assert "\n" not in str(e)
        return
    assert isinstance(config_to_json(cfg), str)
    assert all(math.isfinite(s["d_out"]) for s in cfg["rotor"]["shaft"])
