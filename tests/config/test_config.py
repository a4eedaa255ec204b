"""Rig configuration: shipped files, error messages, Zenoh safety and the reference page."""

from __future__ import annotations

import ipaddress
import json
import os
import re
import subprocess
import sys
import textwrap
import tomllib
import typing
from pathlib import Path
from typing import Any

import annotated_types
import pytest
from pydantic import BaseModel

from luvd.bus import zenoh_config
from luvd.config import (
    EMBEDDED_SIM,
    NAME_PATTERN,
    CameraConfig,
    CaptureConfig,
    LabelClass,
    LabelConfig,
    LightConfig,
    PublishConfig,
    RigConfig,
    SimConfig,
    TlsConfig,
    VerifyConfig,
    ZenohConfig,
    load_rig,
)
from luvd.config.base import MovedKey
from luvd.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
RIGS = ROOT / "deploy" / "rigs"
SIM_TOML = RIGS / "sim.toml"
REAL_TOML = RIGS / "example-real.toml"
DOC = ROOT / "docs" / "configuration.md"
SHIPPED = sorted(RIGS.glob("*.toml"))

#: The smallest valid rig; error cases append to it or are written in full.
MINIMAL = """\
rig = "bench"

[lights.uv]
role = "uv"
host = "127.0.0.1"

[lights.white]
role = "white"
host = "127.0.0.2"

[cameras.cam0]
driver = "sim"
"""


def write(tmp_path: Path, text: str, name: str = "rig.toml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def load_error(path: Path) -> ConfigError:
    """Load ``path``, expect a ConfigError, and check the message's shape."""
    with pytest.raises(ConfigError) as info:
        load_rig(path)
    exc = info.value
    lines = str(exc).splitlines()
    assert len(lines) == len(exc.issues)
    for line, (key, problem) in zip(lines, exc.issues):
        assert line == f"{path}: {key}: {problem}"
    # Raised "from None": a user sees the message, not pydantic's chain.
    assert exc.__cause__ is None and exc.__suppress_context__
    return exc


def problem(exc: ConfigError, key: str) -> str:
    """The message for ``key``; fails listing every issue if there is none."""
    found = [msg for k, msg in exc.issues if k == key]
    assert found, f"no issue for {key!r} in:\n{exc}"
    return found[0]


# -- the shipped rig files ---------------------------------------------------------


def test_both_rig_files_ship() -> None:
    assert SIM_TOML in SHIPPED and REAL_TOML in SHIPPED


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_rig_loads(path: Path) -> None:
    cfg = load_rig(path)
    assert isinstance(cfg, RigConfig)
    assert cfg.lights_with_role("uv") and cfg.lights_with_role("white")
    assert cfg.cameras


def test_embedded_default_is_deploy_sim_toml() -> None:
    assert EMBEDDED_SIM.resolve() == SIM_TOML.resolve()
    assert load_rig() == load_rig(SIM_TOML)
    assert load_rig(None) == load_rig(str(SIM_TOML))


def test_embedded_default_is_the_simulated_rig() -> None:
    cfg = load_rig()
    assert cfg.rig == "sim"
    assert {c.driver for c in cfg.cameras.values()} == {"sim"}
    # Plugs on loopback only: `luvd demo` runs its simulators there.
    assert {light.host for light in cfg.lights.values()} == {"127.0.0.1"}


def test_example_real_rig_describes_real_hardware() -> None:
    cfg = load_rig(REAL_TOML)
    documentation_nets = [ipaddress.ip_network(n) for n in ("192.0.2.0/24", "198.51.100.0/24", "203.0.113.0/24")]

    assert sorted(light.role for light in cfg.lights.values()) == ["uv", "white"]
    for light in cfg.lights.values():
        assert light.driver == "kasa" and light.port == 9999
        # Documentation addresses only (RFC 5737), never a real private range.
        assert any(ipaddress.ip_address(light.host) in net for net in documentation_nets), light.host
        assert light.encryption == "xor" and light.username is None and light.password is None

    (cam,) = cfg.cameras.values()
    assert cam.driver == "opencv" and cam.device == "/dev/video0"
    assert (cam.width, cam.height, cam.fps) == (1280, 720, 30)
    assert len(cam.uv_exposures) == 5
    assert cam.white_balance_k is not None

    assert cfg.publish.encoding == "png"
    for endpoint in cfg.zenoh.listen:
        host = endpoint.split("/", 1)[1].rsplit(":", 1)[0]
        assert any(ipaddress.ip_address(host) in net for net in documentation_nets), endpoint

    raw = tomllib.loads(REAL_TOML.read_text(encoding="utf-8"))
    assert "sim" not in raw, "a real rig has no [sim] table"
    assert all("sim" not in c for c in raw["cameras"].values()), "[cameras.X.sim] does not apply to opencv"


#: Sections the example shows; sections that only configure simulation are left out.
_EXAMPLE_SECTIONS = [
    ZenohConfig,
    TlsConfig,
    LightConfig,
    CameraConfig,
    CaptureConfig,
    VerifyConfig,
    PublishConfig,
    LabelConfig,
    LabelClass,
]


def test_example_real_rig_shows_and_comments_every_key() -> None:
    text = REAL_TOML.read_text(encoding="utf-8")
    lines = text.splitlines()
    # Keys as written, set or commented out ("# username = ...", "# # ..." is prose).
    written = {m.group(1) for m in re.finditer(r"^(?:# )?([a-z_]+) = ", text, re.MULTILINE)}
    assert "rig" in written
    for model in _EXAMPLE_SECTIONS:
        # Keys that are tables ([zenoh.tls], [capture.verify], [cameras.X.sim]) are not written "key = ".
        scalars = {name for name, f in model.model_fields.items() if _section_of(f.annotation)[0] is None}
        missing = scalars - written
        assert not missing, f"{model.__name__} keys not shown in {REAL_TOML.name}: {sorted(missing)}"
    # Every key that is set has a comment right above it.
    for i, line in enumerate(lines):
        if re.match(r"^[a-z_]+ = ", line):
            assert i > 0 and lines[i - 1].lstrip().startswith("#"), f"line {i + 1} has no comment: {line}"


def test_example_real_rig_commented_examples_are_valid(tmp_path: Path) -> None:
    """Uncommenting the TLS and KLAP examples gives a rig that loads."""
    out = []
    for line in REAL_TOML.read_text(encoding="utf-8").splitlines():
        if line == 'encryption = "xor"' and not any(row.startswith("[lights.white]") for row in out):
            continue  # the uv plug switches to klap below
        if line.endswith("# instead of password_env"):
            continue  # one of three ways to give the password
        m = re.match(r"^# ((?:\[zenoh\.tls\])|(?:[a-z_]+ = .*))$", line)
        out.append(m.group(1) if m else line)
    path = write(tmp_path, "\n".join(out) + "\n")
    cfg = load_rig(path)
    assert cfg.zenoh.tls is not None and cfg.zenoh.tls.mtls
    uv = cfg.lights["uv"]
    assert uv.encryption == "klap" and uv.login_version == 2 and uv.username and uv.password_env
    z = zenoh_config(cfg.zenoh)
    assert json.loads(z.get_json("transport/link/tls/enable_mtls")) is True
    assert json.loads(z.get_json("transport/link/tls/root_ca_certificate")) == cfg.zenoh.tls.root_ca


# -- Zenoh: no multicast scouting, explicit endpoints ----------------------------------


def test_multicast_scouting_defaults_off() -> None:
    assert ZenohConfig.model_fields["multicast_scouting"].default is False
    assert ZenohConfig().multicast_scouting is False
    assert json.loads(zenoh_config(ZenohConfig()).get_json("scouting/multicast/enabled")) is False


_EXPLICIT = re.compile(r"^(tcp|tls|udp|quic)/(?P<host>\[[0-9a-fA-F:]+\]|[^:/\[\]]+):(?P<port>\d+)$")


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_rigs_keep_scouting_off_with_explicit_endpoints(path: Path) -> None:
    cfg = load_rig(path)
    assert cfg.zenoh.multicast_scouting is False
    endpoints = [*cfg.zenoh.listen, *cfg.zenoh.connect]
    assert endpoints, "without multicast scouting a rig needs listen or connect endpoints"
    for endpoint in endpoints:
        m = _EXPLICIT.match(endpoint)
        assert m, f"{endpoint!r} is not protocol/host:port"
        assert m["host"] not in ("0.0.0.0", "[::]", "localhost"), f"{endpoint!r} is not an explicit address"
        assert 0 < int(m["port"]) < 65536

    z = zenoh_config(cfg.zenoh)
    assert json.loads(z.get_json("scouting/multicast/enabled")) is False
    assert json.loads(z.get_json("mode")) == cfg.zenoh.mode
    assert json.loads(z.get_json("listen/endpoints")) == cfg.zenoh.listen


# -- error messages ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("extra", "key", "model"),
    [
        ("bogus = 1\n", "bogus", RigConfig),
        ("[zenoh]\nscouting = false\n", "zenoh.scouting", ZenohConfig),
        ('[zenoh.tls]\nroot_ca = "ca.pem"\nca = "x"\n', "zenoh.tls.ca", TlsConfig),
        ("[capture]\nmax_uv = 3\n", "capture.max_uv", CaptureConfig),
        ("[capture.verify]\nmotion = 3\n", "capture.verify.motion", VerifyConfig),
        ('[publish]\nformat = "png"\n', "publish.format", PublishConfig),
        ("[sim]\nlatency = 1\n", "sim.latency", SimConfig),
        ("[cameras.cam0.sim]\nnoise_level = 1\n", "cameras.cam0.sim.noise_level", None),
    ],
    ids=lambda v: v if isinstance(v, str) and "\n" not in v else None,
)
def test_unknown_key_lists_valid_keys(tmp_path: Path, extra: str, key: str, model: type[BaseModel] | None) -> None:
    text = extra + MINIMAL if not extra.startswith("[") else MINIMAL + extra
    exc = load_error(write(tmp_path, text))
    msg = problem(exc, key)
    assert msg.startswith("unknown key; valid keys here are: ")
    fields = model.model_fields if model else CameraConfig.model_fields["sim"].annotation.model_fields  # type: ignore[union-attr]
    for field in fields:
        assert field in msg


def test_unknown_key_in_a_named_table(tmp_path: Path) -> None:
    text = MINIMAL.replace('role = "uv"\n', 'role = "uv"\ncolour = "violet"\n')
    exc = load_error(write(tmp_path, text))
    msg = problem(exc, "lights.uv.colour")
    assert msg == "unknown key; valid keys here are: " + ", ".join(sorted(LightConfig.model_fields))


@pytest.mark.parametrize(
    ("extra", "key", "words"),
    [
        ('[cameras.cam1]\ndriver = "sim"\nwidth = "wide"\n', "cameras.cam1.width", ["integer", "'wide'"]),
        ('[zenoh]\nmulticast_scouting = "maybe"\n', "zenoh.multicast_scouting", ["boolean", "'maybe'"]),
        ('[zenoh]\nlisten = "tcp/127.0.0.1:7447"\n', "zenoh.listen", ["list"]),
        ('[capture]\nmax_uv_s = "five"\n', "capture.max_uv_s", ["number", "'five'"]),
        ("publish = 5\n", "publish", ["table", "[publish]"]),
    ],
    ids=["int", "bool", "list", "float", "table"],
)
def test_wrong_type(tmp_path: Path, extra: str, key: str, words: list[str]) -> None:
    # Top-level keys must precede the tables, so put the extra key first when it has no table.
    text = extra + MINIMAL if not extra.startswith("[") else MINIMAL + extra
    exc = load_error(write(tmp_path, text))
    msg = problem(exc, key)
    for word in words:
        assert word in msg


def test_wrong_type_for_named_tables(tmp_path: Path) -> None:
    text = 'cameras = ["cam0"]\n' + MINIMAL.split("[cameras.cam0]")[0]
    msg = problem(load_error(write(tmp_path, text)), "cameras")
    assert "[cameras.NAME]" in msg


@pytest.mark.parametrize(
    ("old", "new", "key", "valid"),
    [
        ('role = "uv"', 'role = "uvv"', "lights.uv.role", ["'uv'", "'white'", "'uvv'"]),
        ('driver = "sim"', 'driver = "v4l2"', "cameras.cam0.driver", ["'sim'", "'opencv'", "'v4l2'"]),
    ],
)
def test_bad_literal_lists_valid_values(tmp_path: Path, old: str, new: str, key: str, valid: list[str]) -> None:
    exc = load_error(write(tmp_path, MINIMAL.replace(old, new)))
    msg = problem(exc, key)
    for word in valid:
        assert word in msg


@pytest.mark.parametrize(
    ("extra", "key", "valid"),
    [
        ('[zenoh]\nmode = "server"\n', "zenoh.mode", ["'peer'", "'client'", "'router'"]),
        ('[publish]\nencoding = "jpeg"\n', "publish.encoding", ["'raw'", "'png'"]),
        ('[capture]\nordering = "uv_first"\n', "capture.ordering", ["'alternate'", "'white_first'"]),
        ('[cameras.cam0.sim]\ntask = "rope"\n', "cameras.cam0.sim.task", ["'towel'", "'mixed'"]),
    ],
)
def test_bad_literal_in_sections(tmp_path: Path, extra: str, key: str, valid: list[str]) -> None:
    msg = problem(load_error(write(tmp_path, MINIMAL + extra)), key)
    for word in valid:
        assert word in msg


@pytest.mark.parametrize(
    ("extra", "key", "fix"),
    [
        ("[labels.classes.c]\nranges = [{ h = [0, 200] }]\n", "labels.classes.c.ranges.0.h", "0-180"),
        ("[labels.classes.c]\nranges = [{ h = [0, 20], v = [200, 100] }]\n", "labels.classes.c.ranges.0.v", "lo <= hi"),
        ("[labels.classes.c]\nranges = []\n", "labels.classes.c.ranges", "at least 1"),
        (
            "[labels.classes.c]\nranges = [{ h = [0, 20] }]\nexpected_count = 4\n",
            "labels.classes.c.expected_count",
            "keypoints",
        ),
        ("[labels.classes.c]\nranges = [{ h = [0, 20] }]\nroi = [0, 0, 0, 10]\n", "labels.classes.c.roi", "width"),
        (
            "[labels.classes.c]\nranges = [{ h = [0, 20] }]\ncleanup = { open = 3 }\n",
            "labels.classes.c.cleanup.open",
            "open_px",
        ),
        ('[labels]\nhdr = "exposure"\n', "labels.hdr", "'mertens'"),
    ],
)
def test_bad_label_rules_name_the_key(tmp_path: Path, extra: str, key: str, fix: str) -> None:
    assert fix in problem(load_error(write(tmp_path, MINIMAL + extra)), key)


@pytest.mark.parametrize(
    ("old", "new", "key", "bad"),
    [
        ("[lights.uv]", '[lights."my lamp"]', "lights.my lamp", "my lamp"),
        ("[lights.uv]", '[lights."uv/left"]', "lights.uv/left", "uv/left"),
        ("[cameras.cam0]", '[cameras."cam 0"]', "cameras.cam 0", "cam 0"),
        ("[cameras.cam0]", '[cameras."a/b"]', "cameras.a/b", "a/b"),
        ("[cameras.cam0]", '[cameras."cam*"]', "cameras.cam*", "cam*"),
        ('rig = "bench"', 'rig = "my rig"', "rig", "my rig"),
        ('rig = "bench"', 'rig = "lab/bench"', "rig", "lab/bench"),
        ('rig = "bench"', 'rig = ""', "rig", ""),
        ('rig = "bench"', f'rig = "{"r" * 65}"', "rig", "r" * 65),
    ],
)
def test_bad_name(tmp_path: Path, old: str, new: str, key: str, bad: str) -> None:
    exc = load_error(write(tmp_path, MINIMAL.replace(old, new)))
    msg = problem(exc, key)
    assert repr(bad) in msg
    assert "not a valid name" in msg and "letters, digits, '_' or '-'" in msg


@pytest.mark.parametrize(
    ("old", "key"),
    [
        ('rig = "bench"\n', "rig"),
        ('host = "127.0.0.1"\n', "lights.uv.host"),
        ('role = "white"\n', "lights.white.role"),
        ('driver = "sim"\n', "cameras.cam0.driver"),
    ],
)
def test_missing_required_key(tmp_path: Path, old: str, key: str) -> None:
    exc = load_error(write(tmp_path, MINIMAL.replace(old, "")))
    assert problem(exc, key) == "required key is missing"


def test_missing_section(tmp_path: Path) -> None:
    text = MINIMAL.split("[cameras.cam0]")[0]
    assert problem(load_error(write(tmp_path, text)), "cameras") == "required key is missing"


def test_empty_cameras_table(tmp_path: Path) -> None:
    text = "cameras = {}\n" + MINIMAL.split("[cameras.cam0]")[0]
    msg = problem(load_error(write(tmp_path, text)), "cameras")
    assert "at least one camera" in msg


@pytest.mark.parametrize(("present", "absent"), [("white", "uv"), ("uv", "white")])
def test_rig_needs_both_roles(tmp_path: Path, present: str, absent: str) -> None:
    text = MINIMAL.replace(f'role = "{absent}"', f'role = "{present}"')
    exc = load_error(write(tmp_path, text))
    assert problem(exc, "lights") == f"needs at least one plug with role {absent!r}"


def test_rig_with_no_lights_names_both_roles(tmp_path: Path) -> None:
    text = 'rig = "bench"\nlights = {}\n[cameras.cam0]\ndriver = "sim"\n'
    msg = problem(load_error(write(tmp_path, text)), "lights")
    assert "'uv'" in msg and "'white'" in msg


def test_two_lights_on_one_host_and_port(tmp_path: Path) -> None:
    text = MINIMAL.replace('host = "127.0.0.2"', 'host = "127.0.0.1"')
    exc = load_error(write(tmp_path, text))
    assert problem(exc, "lights.white.port") == "127.0.0.1:9999 is already used by light 'uv'"


def test_two_lights_on_sockets_of_one_strip(tmp_path: Path) -> None:
    text = MINIMAL.replace('host = "127.0.0.1"', 'host = "127.0.0.1"\noutlet = 0')
    text = text.replace('host = "127.0.0.2"', 'host = "127.0.0.1"\noutlet = "UV lamps"')
    cfg = load_rig(write(tmp_path, text))
    assert (cfg.lights["uv"].outlet, cfg.lights["white"].outlet) == (0, "UV lamps")


@pytest.mark.parametrize(
    ("uv", "white", "key", "message"),
    [
        ("outlet = 2", "outlet = 2", "lights.white.port", "outlet 2 of 127.0.0.1:9999 is already used by light 'uv'"),
        ("outlet = 2", "", "lights.white.outlet", "127.0.0.1:9999 is shared with light 'uv': lights on one strip"),
    ],
    ids=["same-socket", "one-without-outlet"],
)
def test_lights_sharing_a_strip_each_name_their_own_socket(
    tmp_path: Path, uv: str, white: str, key: str, message: str
) -> None:
    text = MINIMAL.replace('host = "127.0.0.1"', f'host = "127.0.0.1"\n{uv}')
    text = text.replace('host = "127.0.0.2"', f'host = "127.0.0.1"\n{white}')
    assert problem(load_error(write(tmp_path, text)), key).startswith(message)


@pytest.mark.parametrize("value", ["true", "-1", '""', "2.5", "64"])
def test_an_outlet_is_an_index_or_a_name(tmp_path: Path, value: str) -> None:
    text = MINIMAL.replace('host = "127.0.0.1"', f'host = "127.0.0.1"\noutlet = {value}')
    assert problem(load_error(write(tmp_path, text)), "lights.uv.outlet").startswith(
        "a strip's socket: its index from 0 (outlet = 1) or its name in the Kasa app"
    )


def test_an_outlet_on_a_smart_plug_is_refused(tmp_path: Path) -> None:
    light = 'host = "127.0.0.1"\nprotocol = "smart"\nusername = "a@b.c"\npassword = "p"\noutlet = 1'
    text = MINIMAL.replace('host = "127.0.0.1"', light)
    assert "SMART strips (P300, EP40M) are not supported" in problem(
        load_error(write(tmp_path, text)), "lights.uv.outlet"
    )


def test_same_host_on_different_ports_is_fine(tmp_path: Path) -> None:
    text = MINIMAL.replace('host = "127.0.0.2"', 'host = "127.0.0.1"\nport = 9998')
    cfg = load_rig(write(tmp_path, text))
    assert {light.port for light in cfg.lights.values()} == {9999, 9998}


def test_klap_without_credentials(tmp_path: Path) -> None:
    text = MINIMAL.replace('role = "uv"', 'role = "uv"\nencryption = "klap"')
    msg = problem(load_error(write(tmp_path, text)), "lights.uv.encryption")
    assert "username and password" in msg and "'xor'" in msg


def test_klap_with_credentials_loads(tmp_path: Path) -> None:
    text = MINIMAL.replace(
        'role = "uv"', 'role = "uv"\nencryption = "klap"\nusername = "u@example.org"\npassword = "p"'
    )
    assert load_rig(write(tmp_path, text)).lights["uv"].encryption == "klap"


@pytest.mark.parametrize("given", ['username = "u@example.org"', 'password = "secret"'])
def test_half_a_credential_pair(tmp_path: Path, given: str) -> None:
    text = MINIMAL.replace('role = "white"', f'role = "white"\n{given}')
    msg = problem(load_error(write(tmp_path, text)), "lights.white.username")
    assert msg == "set both username and password, or neither"


@pytest.mark.parametrize(
    ("extra", "key", "words"),
    [
        ('[lights.extra]\nrole = "uv"\nhost = "h"\nport = 70000\n', "lights.extra.port", ["65535", "70000"]),
        ("[zenoh]\nlease_ms = 100\n", "zenoh.lease_ms", ["500", "100"]),
        ("[capture]\nmax_uv_s = 0\n", "capture.max_uv_s", ["greater than 0"]),
        ('[cameras.cam1]\ndriver = "sim"\nuv_exposures = []\n', "cameras.cam1.uv_exposures", ["at least 1"]),
    ],
)
def test_out_of_range(tmp_path: Path, extra: str, key: str, words: list[str]) -> None:
    msg = problem(load_error(write(tmp_path, MINIMAL + extra)), key)
    for word in words:
        assert word in msg


def test_default_deadline_above_max(tmp_path: Path) -> None:
    text = MINIMAL + "[capture]\ndefault_deadline_ms = 5000\nmax_deadline_ms = 1000\n"
    msg = problem(load_error(write(tmp_path, text)), "capture.default_deadline_ms")
    assert "capture.max_deadline_ms" in msg


def test_opencv_camera_needs_a_device(tmp_path: Path) -> None:
    text = MINIMAL.replace('driver = "sim"', 'driver = "opencv"')
    msg = problem(load_error(write(tmp_path, text)), "cameras.cam0.device")
    assert "/dev/video0" in msg


@pytest.mark.parametrize(
    ("value", "key", "words"),
    [("[80, 40]", "sim.relay_latency_ms", ["low <= high"]), ("[40]", "sim.relay_latency_ms.1", ["too few items"])],
)
def test_bad_relay_latency_range(tmp_path: Path, value: str, key: str, words: list[str]) -> None:
    msg = problem(load_error(write(tmp_path, MINIMAL + f"[sim]\nrelay_latency_ms = {value}\n")), key)
    for word in words:
        assert word in msg


def test_toml_syntax_error_names_the_file(tmp_path: Path) -> None:
    path = write(tmp_path, MINIMAL + "[capture\nmax_uv_s = 5\n")
    exc = load_error(path)
    assert exc.key == "(syntax)"
    assert str(exc).startswith(f"{path}: (syntax): not valid TOML")
    assert "line" in str(exc)


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    exc = load_error(path)
    assert exc.issues == [("(file)", "no such file; pass --config with a rig TOML file")]
    assert str(exc) == f"{path}: (file): no such file; pass --config with a rig TOML file"


def test_unreadable_file(tmp_path: Path) -> None:
    exc = load_error(tmp_path)  # a directory: read_text fails with an OSError
    assert exc.key == "(file)" and "cannot read it" in str(exc)


def test_file_that_is_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(MINIMAL.encode() + b"# caf\xe9\n")
    exc = load_error(path)
    assert exc.key == "(file)" and "UTF-8" in str(exc)


def test_several_problems_are_reported_at_once(tmp_path: Path) -> None:
    text = (
        MINIMAL.replace('rig = "bench"', 'rig = "my rig"')
        .replace('role = "uv"', 'role = "uvv"\ncolour = "violet"')
        .replace('driver = "sim"', 'driver = "sim"\nwidth = "wide"')
        + '[zenoh]\nmode = "server"\n'
    )
    path = write(tmp_path, text)
    exc = load_error(path)
    keys = [key for key, _ in exc.issues]
    assert set(keys) == {"rig", "lights.uv.role", "lights.uv.colour", "cameras.cam0.width", "zenoh.mode"}
    lines = str(exc).splitlines()
    assert len(lines) == 5 and all(line.startswith(f"{path}: ") for line in lines)


def test_error_for_the_default_sim_file_would_name_it(tmp_path: Path) -> None:
    """A ConfigError from any rig file names that file: here a broken copy of sim.toml."""
    text = SIM_TOML.read_text(encoding="utf-8").replace('role = "uv"', 'role = "UV"')
    path = write(tmp_path, text, "sim.toml")
    msg = problem(load_error(path), "lights.uv.role")
    assert "'uv' or 'white'" in msg


# -- the command line ----------------------------------------------------------------------------


def _run_luvd(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "luvd", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_serve_with_bad_config_exits_2_and_names_file_and_key(tmp_path: Path) -> None:
    text = MINIMAL.replace('role = "uv"', 'role = "uv"\ncolour = "violet"').replace('role = "white"', 'role = "uvv"')
    path = write(tmp_path, text)
    proc = _run_luvd("serve", "--config", str(path))
    assert proc.returncode == 2, proc.stderr
    assert f"{path}: lights.uv.colour: unknown key" in proc.stderr
    assert f"{path}: lights.white.role: " in proc.stderr
    assert "Traceback" not in proc.stderr


def test_serve_with_missing_config_exits_2(tmp_path: Path) -> None:
    path = tmp_path / "absent.toml"
    proc = _run_luvd("serve", "--config", str(path))
    assert proc.returncode == 2, proc.stderr
    assert f"{path}: (file): no such file" in proc.stderr
    assert "Traceback" not in proc.stderr


# -- docs/configuration.md matches the models ----------------------------------------------------


def _sections() -> list[tuple[str, type[BaseModel]]]:
    """Every model with its TOML table path ("" for the top level, NAME for named tables)."""
    out: list[tuple[str, type[BaseModel]]] = []

    def walk(path: str, model: type[BaseModel]) -> None:
        out.append((path, model))
        for name, field in model.model_fields.items():
            sub, named = _section_of(field.annotation)
            if sub is not None:
                child = f"{path}.{name}" if path else name
                walk(f"{child}.NAME" if named else child, sub)

    walk("", RigConfig)
    return out


def _section_of(annotation: Any) -> tuple[type[BaseModel] | None, bool]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation, False
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is dict:
        return _section_of(args[1])[0], True
    for arg in args:
        if isinstance(arg, type) and issubclass(arg, BaseModel):
            return arg, False
    return None, False


def _heading(path: str) -> str:
    return "Top level" if not path else f"`[{path}]`"


def _doc_tables() -> dict[str, dict[str, list[str]]]:
    """Heading -> key -> the row's cells, for every "## " section of the doc."""
    tables: dict[str, dict[str, list[str]]] = {}
    current: dict[str, list[str]] | None = None
    for line in DOC.read_text(encoding="utf-8").splitlines():
        if line.startswith("## "):
            current = tables.setdefault(line[3:].strip(), {})
        elif current is not None and line.startswith("| `"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            assert len(cells) == 5, f"row needs 5 cells (a stray '|'?): {line}"
            key = cells[0].strip("`")
            assert key not in current, f"{key} documented twice"
            current[key] = cells
    return tables


def _toml_type(annotation: Any) -> str:
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:  # a constrained type (Name): what it constrains
        return _toml_type(args[0])
    if origin is typing.Literal:
        return "string"
    if origin in (list, tuple):
        inner = {_toml_type(a) for a in args if a is not Ellipsis}
        (kind,) = inner
        return f"array of {kind}s"
    if origin is dict or (isinstance(annotation, type) and issubclass(annotation, BaseModel)):
        return "table"
    if origin is not None:  # X | None, or X | Y | None: "X or Y"
        return " or ".join(_toml_type(arg) for arg in args)
    return {str: "string", int: "integer", float: "float", bool: "boolean"}[annotation]


def _as_toml(value: Any) -> Any:
    return [_as_toml(v) for v in value] if isinstance(value, (list, tuple)) else value


def _bounds(metadata: list[Any]) -> set[str]:
    signs = {
        annotated_types.Ge: ("≥", "ge"),
        annotated_types.Gt: (">", "gt"),
        annotated_types.Le: ("≤", "le"),
        annotated_types.Lt: ("<", "lt"),
    }
    out = set()
    for item in metadata:
        for cls, (sign, attr) in signs.items():
            if isinstance(item, cls):
                out.add(f"{sign} {getattr(item, attr)}")
    return out


def test_doc_lists_every_section() -> None:
    tables = _doc_tables()
    wanted = {_heading(path) for path, _ in _sections()}
    assert wanted <= set(tables), f"sections missing from {DOC.name}: {sorted(wanted - set(tables))}"
    stale = {h for h in tables if h.startswith("`[") and h not in wanted}
    assert not stale, f"{DOC.name} documents sections no model has: {sorted(stale)}"


@pytest.mark.parametrize(("path", "model"), _sections(), ids=lambda v: v if isinstance(v, str) else None)
def test_doc_matches_model(path: str, model: type[BaseModel]) -> None:
    rows = _doc_tables().get(_heading(path))
    assert rows is not None, f"{DOC.name} has no section {_heading(path)}"
    fields = model.model_fields
    assert set(rows) == set(fields), (
        f"{_heading(path)} in {DOC.name}: missing {sorted(set(fields) - set(rows))}, stale {sorted(set(rows) - set(fields))}"
    )
    for name, field in fields.items():
        _key, kind, default, valid, meaning = rows[name]
        where = f"{_heading(path)} `{name}`"
        assert meaning, f"{where}: no meaning"
        assert kind == _toml_type(field.annotation), f"{where}: type {kind!r}"

        sub, _ = _section_of(field.annotation)
        if field.is_required():
            assert default == "required", f"{where}: is required"
        elif sub is not None:
            expected = "unset" if field.get_default(call_default_factory=True) is None else "see section"
            assert default == expected, f"{where}: default should read {expected!r}"
        else:
            value = field.get_default(call_default_factory=True)
            if value is None:
                assert default == "unset", f"{where}: default is unset"
            else:
                assert default.startswith("`") and default.endswith("`"), f"{where}: default {default!r}"
                documented = tomllib.loads(f"v = {default[1:-1]}")["v"]
                assert repr(documented) == repr(_as_toml(value)), f"{where}: default {documented!r} != {value!r}"

        literal = field.annotation if typing.get_origin(field.annotation) is typing.Literal else None
        if literal is not None:
            for option in typing.get_args(literal):
                assert f"`{json.dumps(option)}`" in valid, f"{where}: {option!r} not listed as valid"
        documented_bounds = set(re.findall(r"`([≥≤<>] -?[\d.]+)`", valid))
        assert documented_bounds == _bounds(field.metadata), f"{where}: bounds {documented_bounds}"
        lengths = {type(m).__name__: m for m in field.metadata}
        if "MinLen" in lengths and "MaxLen" in lengths:
            assert f"{lengths['MinLen'].min_length} to {lengths['MaxLen'].max_length} values" in valid, where
        if any(getattr(m, "pattern", None) == NAME_PATTERN for m in field.metadata):
            assert "[name](#names)" in valid, f"{where}: link to the naming rules"


def test_exposure_delay_frames_is_a_camera_setting_and_the_old_sim_key_is_read_with_a_warning(tmp_path: Path) -> None:
    text = EMBEDDED_SIM.read_text(encoding="utf-8")
    assert "exposure_delay_frames = 2\n\n[cameras.cam0.sim]" in text
    old = text.replace(
        "exposure_delay_frames = 2\n\n[cameras.cam0.sim]\n", "\n[cameras.cam0.sim]\nexposure_delay_frames = 3\n"
    )
    path = tmp_path / "old.toml"
    path.write_text(old, encoding="utf-8")
    with pytest.warns(
        MovedKey,
        match=rf"{re.escape(str(path))}: cameras\.cam0\.sim\.exposure_delay_frames is read as cameras\.cam0\.exposure_delay_frames",
    ):
        cfg = load_rig(path)
    assert cfg.cameras["cam0"].exposure_delay_frames == 3
    assert "exposure_delay_frames" not in type(cfg.cameras["cam0"].sim).model_fields


def test_the_old_and_new_exposure_delay_keys_must_agree(tmp_path: Path) -> None:
    text = EMBEDDED_SIM.read_text(encoding="utf-8").replace(
        "[cameras.cam0.sim]\n", "[cameras.cam0.sim]\nexposure_delay_frames = 4\n"
    )
    path = tmp_path / "both.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as err:
        load_rig(path)
    assert "cameras.cam0.sim.exposure_delay_frames" in str(err.value)
    assert "keep only cameras.cam0.exposure_delay_frames" in str(err.value)
