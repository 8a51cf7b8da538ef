"""companion.config: defaults, base file + drop-ins, env var, overrides, errors, the sample."""
from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from companion import config as C
from companion.config import ConfigError, default_config, load_config, parse_override, render_sample

# fast and extra-free: CI runs these in the board's install too (Python 3.10, core only)
pytestmark = pytest.mark.board

SAMPLE = Path(C.__file__).with_name("companion.sample.toml")
KEY_LINE = re.compile(r"^# ([a-z][A-Za-z0-9_]*) = ")


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


@pytest.fixture
def base(tmp_path) -> Path:
    return write(tmp_path / "etc" / "companion.toml", '[link]\nendpoint = "/dev/ttyTHS1"\nbaud = 57600\n')


def test_defaults_without_any_file(tmp_path):
    # env without PRC_COMPANION_CONFIG; the default path does not exist on a test machine
    # (if it did, load_config would read it, so compare with an explicit empty file instead)
    empty = write(tmp_path / "empty.toml", "")
    cfg = load_config(empty, env={})
    assert cfg == default_config()
    assert cfg.link.endpoint == "udpin:127.0.0.1:14540"  # loopback by default
    assert cfg.link.baud == 921600 and cfg.link.source_component == 191
    assert cfg.link.signing_key is None
    assert cfg.refit.period_s == 10.0 and cfg.shutdown.on_sigterm == "land"
    assert cfg.origin("link.baud") == "default"
    if not C.DEFAULT_PATH.exists():
        assert load_config(env={}) == default_config()
        assert load_config(env={}).files == ()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.link.baud = 1  # type: ignore[misc]


def test_dropins_override_in_lexical_order(base):
    d = base.with_name("companion.toml.d")
    write(d / "20-late.toml", "[link]\nbaud = 115200\n[refit]\nperiod_s = 5\n")
    write(d / "10-early.toml", "[link]\nbaud = 460800\nsource_system = 7\n")
    write(d / "README", "[nonsense\n")  # not *.toml: ignored
    cfg = load_config(base, env={})
    assert cfg.link.endpoint == "/dev/ttyTHS1"  # base
    assert cfg.link.source_system == 7  # 10-early
    assert cfg.link.baud == 115200  # 20-late wins over 10-early
    assert cfg.refit.period_s == 5.0 and isinstance(cfg.refit.period_s, float)
    assert cfg.files == (base, d / "10-early.toml", d / "20-late.toml")
    assert cfg.origin("link.baud") == str(d / "20-late.toml")
    assert cfg.origin("link.endpoint") == str(base)


def test_env_var_points_elsewhere(tmp_path, base):
    other = write(tmp_path / "other" / "x.toml", "[vehicle]\nmass_kg = 2.5\n")
    write(tmp_path / "other" / "x.toml.d" / "a.toml", "[vehicle]\nhover_thrust = 0.42\n")
    cfg = load_config(env={"PRC_COMPANION_CONFIG": str(other)})
    assert cfg.vehicle.mass_kg == 2.5 and cfg.vehicle.hover_thrust == 0.42
    assert cfg.link.baud == 921600  # base (not named) is not read
    # an explicit path wins over the environment
    assert load_config(base, env={"PRC_COMPANION_CONFIG": str(other)}).link.baud == 57600
    with pytest.raises(ConfigError, match=r"missing\.toml: no such file .*PRC_COMPANION_CONFIG"):
        load_config(env={"PRC_COMPANION_CONFIG": str(tmp_path / "missing.toml")})


def test_cli_overrides_win(base):
    write(base.with_name("companion.toml.d") / "10.toml", "[link]\nbaud = 115200\n")
    cfg = load_config(base, {"link.baud": 9600, "feedforward.enabled": "false", "refit.alpha": "1e-3",
                             "link.endpoint": "tcp:127.0.0.1:5760"}, env={})
    assert cfg.link.baud == 9600
    assert cfg.feedforward.enabled is False and cfg.refit.alpha == 1e-3
    assert cfg.link.endpoint == "tcp:127.0.0.1:5760"
    assert cfg.origin("link.baud") == "command line"
    assert parse_override("link.baud=57600") == ("link.baud", 57600)
    assert parse_override("predictor.model_path = /x/y.npz") == ("predictor.model_path", "/x/y.npz")
    with pytest.raises(ConfigError, match=r"command line: \[link\] unknown key 'bad'"):
        load_config(base, {"link.bad": 1}, env={})
    with pytest.raises(ConfigError, match=r"command line: \[link\] baud = 'fast': expected an integer"):
        load_config(base, {"link.baud": "fast"}, env={})


@pytest.mark.parametrize("text, pattern", [
    ("[link]\nbogus = 1\n", r"\[link\] unknown key 'bogus'; known keys: endpoint, baud"),
    ("[radio]\nx = 1\n", r"unknown section \[radio\]; known sections: link, vehicle"),
    ("[link]\nbaud = 'fast'\n", r"\[link\] baud = 'fast': expected an integer"),
    ("[link]\nbaud = 57600.0\n", r"\[link\] baud = 57600.0: expected an integer"),
    ("[feedforward]\nenabled = 1\n", r"\[feedforward\] enabled = 1: expected true or false"),
    ("[link]\nsource_system = 0\n", r"\[link\] source_system = 0: out of range, expected 1\.\.255"),
    ("[refit]\nholdout_fraction = 0.7\n", r"holdout_fraction = 0\.7: out of range, expected 0\.\.0\.5"),
    ("[vehicle]\nmass_kg = 0\n", r"mass_kg = 0: out of range, expected > 0"),
    ("[vehicle]\nhover_thrust = 1.0\n", r"hover_thrust = 1\.0: out of range"),
    ("[predictor]\nname = 'lstm'\n", r"\[predictor\] name = 'lstm': expected one of \"none\", \"prc\""),
    ("[shutdown]\non_sigterm = 'crash'\n", r"on_sigterm = 'crash': expected one of \"land\", \"hold\", \"handback\""),
    ("[link]\nendpoint = 'udp:1.2.3.4'\n", r"endpoint = 'udp:1\.2\.3\.4': unknown endpoint form .*udpin:HOST:PORT"),
    ("[link]\nendpoint = 'udpin:host:99999'\n", r"endpoint = 'udpin:host:99999': port '99999' out of range"),
    ("[link]\nendpoint = 'udpout:1.2.3.4'\n", r"expected udpout:HOST:PORT"),
    ("[link]\nendpoint = 'tcpin::5760'\n", r"malformed host ''"),
    ("[link]\nendpoint = 'ttyTHS1'\n", r"unknown endpoint form"),
    ("[link]\nsigning_key_hex = 'abcd'\n", r"signing_key_hex = 'abcd': expected .*64 hex digits"),
    ("[link]\nsigning_key_hex = '" + "g" * 64 + "'\n", r"signing_key_hex = 'g+': expected"),
    ("[link]\nrequire_signing = true\n", r"require_signing = true: needs signing_key_hex"),
    ("[trajectory]\nband_min_m = 2.5\n", r"band_max_m = 2\.0: must be greater than band_min_m = 2\.5"),
    ("link = 3\n", r"link = 3: expected a table \[link\]"),
    ("[link\n", r"not valid TOML"),
])
def test_bad_values_name_file_and_key(tmp_path, text, pattern):
    f = write(tmp_path / "companion.toml.d" / "10-link.toml", text)
    base = write(tmp_path / "companion.toml", "")
    with pytest.raises(ConfigError) as exc:
        load_config(base, env={})
    msg = str(exc.value)
    assert "companion.toml.d/10-link.toml" in msg and str(f) in msg, msg
    assert re.search(pattern, msg), msg


def test_good_endpoints_and_signing_key(tmp_path):
    for ep in ["udpin:0.0.0.0:14540", "udpout:192.168.1.2:14550", "tcp:localhost:5760", "tcpin:0.0.0.0:5760",
               "/dev/ttyTHS1", "/dev/serial/by-id/usb-FTDI_FT232R_A50285BI-if00-port0"]:
        assert load_config(write(tmp_path / "e.toml", f"[link]\nendpoint = '{ep}'\n"), env={}).link.endpoint == ep
    key = "00112233445566778899aabbccddeeff" * 2
    cfg = load_config(write(tmp_path / "k.toml", f"[link]\nsigning_key_hex = '{key}'\nrequire_signing = true\n"), env={})
    assert cfg.link.signing_key == bytes.fromhex(key) and len(cfg.link.signing_key) == 32


def test_sample_is_rendered_from_schema():
    assert SAMPLE.read_text() == render_sample(), (
        "companion/companion.sample.toml is stale; regenerate it (command in its header)")


def test_sample_loads_as_is_and_uncommented(tmp_path):
    text = render_sample()
    assert load_config(write(tmp_path / "as-is.toml", text), env={}) == default_config()
    lines, n_keys, section = [], 0, None
    for line in text.splitlines():
        if line.startswith("["):
            section = line.strip("[]")
        m = KEY_LINE.match(line)
        if m:
            assert m.group(1) in C.SCHEMA[section], line
            line, n_keys = line[2:], n_keys + 1
        lines.append(line)
    assert n_keys == sum(len(keys) for keys in C.SCHEMA.values())  # every key is in the sample
    cfg = load_config(write(tmp_path / "uncommented.toml", "\n".join(lines) + "\n"), env={})
    assert cfg.to_dict() == default_config().to_dict()
    assert all(origin != "default" for origin in cfg.origins.values()) and len(cfg.origins) == n_keys


def test_schema_defaults_are_valid():
    for section, keys in C.SCHEMA.items():
        for name, key in keys.items():
            assert key.validate(key.default)[1] is None, f"[{section}] {name}"
            assert key.doc and "\n" not in key.doc


@pytest.mark.parametrize("text, pattern", [
    ("[link]\nendpoint = 'udpin:999.1.1.1:14540'\n", r"host '999\.1\.1\.1' is not an IPv4 address"),
    ("[link]\nendpoint = 'udpin:127.0.0.1:0'\n", r"port '0' out of range"),
    ("[refit]\nperiod_s = 1e-300\n", r"period_s = 1e-300: out of range, expected 1\.\.86400"),
    ("[refit]\nperiod_s = inf\n", r"period_s = inf: expected a finite number"),
    ("[link]\nstale_s = 0.001\n", r"stale_s = 0\.001: out of range, expected 0\.01\.\.5"),
    ("[refit]\noffset_tau_s = 0.001\n", r"at least one control tick \(0\.01 s\)"),
    ("[trajectory]\nduration_s = 0.001\n", r"at least one control tick"),
    ("[vehicle]\nmotor_tau_s = 5.0\n", r"motor_tau_s = 5\.0: out of range"),
])
def test_values_outside_physical_ranges_are_refused(tmp_path, text, pattern):
    f = write(tmp_path / "c.toml", text)
    with pytest.raises(ConfigError, match=pattern):
        load_config(f, env={})


def test_a_config_file_that_is_not_utf8_text_is_one_clear_error(tmp_path):
    f = tmp_path / "c.toml"
    f.write_bytes(b"[link]\nendpoint = \"\xff\xfe\"\n")
    with pytest.raises(ConfigError, match=r"c\.toml: not a UTF-8 text file"):
        load_config(f, env={})
    assert load_config(write(tmp_path / "ok.toml", "[refit]\noffset_tau_s = 0\nperiod_s = 1\n"), env={}).refit.period_s == 1.0
