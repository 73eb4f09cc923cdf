"""Drone files: the shipped examples, every bad field named at once, SDs sharing a process."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from deploy_helpers import REPO, sd_file

from companion.deploy.config import ConfigError, load_config
from companion.deploy.hosting import hosted_together
from companion.deploy.tomlwrite import dump_config


def _localised(example: Path, tmp: Path) -> Path:
    """The example with /etc, /opt and /var paths moved into ``tmp`` (and those files made)."""
    from groundstation.certs import init_fleet

    text = example.read_text()
    for root in ("/etc/aeroresq", "/opt/aeroresq", "/var/lib/aeroresq", "/var/log/aeroresq"):
        text = text.replace(root, str(tmp / root.strip("/").replace("/", "_")))
    etc = tmp / "etc_aeroresq"
    init_fleet(etc / "certs", ["sd0", "cd0", "bs"])
    (etc / "fleet.key").write_text("ab" * 32 + "\n")
    models = tmp / "opt_aeroresq" / "models"
    models.mkdir(parents=True)
    (tmp / "var_lib_aeroresq" / "groundmaps" / "paradise").mkdir(parents=True)
    out = tmp / example.name
    out.write_text(text)
    return out


@pytest.mark.parametrize("name", ["sd.toml", "cd.toml"])
def test_the_shipped_examples_load_once_their_files_exist(tmp_path: Path, name: str) -> None:
    example = REPO / "deploy" / name
    # On this machine /etc/aeroresq does not exist: the only problems are the missing files.
    with pytest.raises(ConfigError) as ei:
        load_config(example)
    assert {p.field for p in ei.value.problems} <= {
        "mavlink.signing_key",
        "model.dir",
        "tls.certs_dir",
        "mission.groundmap",
    }
    cfg = load_config(_localised(example, tmp_path))
    assert cfg.role == name[:2] and cfg.id == f"{name[:2]}0"
    assert cfg.mavlink is not None and cfg.mavlink.url == "serial:/dev/ttyTHS1:921600"
    assert cfg.mavlink.signing_key and cfg.certs_dir
    if cfg.role == "sd":
        assert cfg.camera is not None and cfg.camera.source == "gstreamer"
        assert cfg.model.backend == "tensorrt" and len(cfg.coordinators) == 2
        assert cfg.stats_file and cfg.stats_file.endswith("sd0.stats.json")
    else:
        assert cfg.store_uri and cfg.store_uri.startswith("iotdb:")
        cd = cfg.to_cd_config()
        assert cd.c_id == "cd0" and cd.hover_latlon == (39.774, -121.571)
        assert cd.mavlink_url == cfg.mavlink.url and cd.extra["link_options"].component_id == 191


def test_every_bad_field_is_named_with_what_it_should_be(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(
        """
[drone]
id = "sd 0"
role = "scout"
[mavlink]
url = "serial:/dev/ttyTHS1:12345"
component_id = 300
link_timeout_s = "fast"
[camera]
source = "v4l2"
device = "video0"
fps = -1
[model]
backend = "onnx"
device = "gpu"
[fleet]
base_station = "nowhere"
[store]
uri = "postgres:db"
[wings]
span_m = 2
"""
    )
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    fields = {pr.field: pr for pr in ei.value.problems}
    for f in (
        "drone.id",
        "drone.role",
        "mavlink.url",
        "mavlink.component_id",
        "mavlink.link_timeout_s",
        "camera.device",
        "camera.fps",
        "model.device",
        "fleet.base_station",
        "store.uri",
        "wings",
    ):
        assert f in fields, f
    msg = str(ei.value)
    assert "mavlink.url: got 'serial:/dev/ttyTHS1:12345'; expected a standard baud rate" in msg
    assert "camera.device: got 'video0'; expected a V4L2 device such as /dev/video0" in msg
    assert "model.device: got 'gpu'; expected 'cpu' for backend 'onnx'" in msg
    assert "drone.role: got 'scout'; expected one of 'sd', 'cd'" in msg


def test_a_missing_table_and_broken_toml_are_named(tmp_path: Path) -> None:
    p = tmp_path / "sd.toml"
    p.write_text('[drone]\nid = "sd0"\nrole = "sd"\n')
    with pytest.raises(ConfigError) as ei:
        load_config(p)
    assert {"mavlink", "camera", "fleet.coordinators"} <= {x.field for x in ei.value.problems}
    p.write_text('[drone\nid = "sd0"\n')
    with pytest.raises(ConfigError, match=r"\(syntax\)"):
        load_config(p)


def test_written_files_round_trip_and_sds_share_one_process(tmp_path: Path) -> None:
    a = sd_file(tmp_path, sd="sd0", url="tcp:127.0.0.1:5760")
    b = sd_file(tmp_path, sd="sd1", url="serial:/dev/ttyUSB0:57600")
    assert tomllib.loads(a.read_text())["drone"] == {"id": "sd0", "role": "sd"}
    sd = hosted_together([load_config(a), load_config(b)])
    assert sd.sd_ids == ["sd0", "sd1"]
    assert sd.mavlink_urls == {"sd0": "tcp:127.0.0.1:5760", "sd1": "serial:/dev/ttyUSB0:57600"}
    assert sd.extra["link_options"]["sd1"].link_timeout_s == 3.0
    assert sd.frames_dir.endswith("images") and sd.detector == "replay"
    # Process-wide fields must agree: the error says which and where.
    c = sd_file(
        tmp_path, sd="sd2", url="tcp:127.0.0.1:5770", extra={"mission": {"duration_s": 5.0}}
    )
    with pytest.raises(ConfigError, match=r"sd2.toml: duration_s"):
        hosted_together([load_config(a), load_config(c)])
    with pytest.raises(ConfigError, match="a different id in each file"):
        hosted_together([load_config(a), load_config(a)])


def test_dump_config_refuses_what_toml_cannot_hold() -> None:
    with pytest.raises(ValueError, match="cannot write"):
        dump_config({"drone": {"id": object()}})


def test_peers_from_the_registry_replace_the_static_lists(tmp_path: Path) -> None:
    url = "tcp:127.0.0.1:5760"
    ok = load_config(
        sd_file(
            tmp_path,
            url=url,
            extra={
                "fleet": {
                    "coordinators": None,
                    "peers": "registry",
                    "base_station": "10.0.0.1:50051",
                }
            },
        )
    )
    assert ok.peers_mode == "registry" and ok.coordinators == () and ok.register
    assert hosted_together([ok]).coordinators == []  # they come from the registry at run time
    # Without a base station, with a static list too, or opted out of registering: all named.
    bad = sd_file(
        tmp_path,
        url=url,
        extra={"fleet": {"peers": "registry", "register": False, "advertise": "two words"}},
        name="bad.toml",
    )
    with pytest.raises(ConfigError) as ei:
        load_config(bad)
    assert {p.field for p in ei.value.problems} == {
        "fleet.base_station",
        "fleet.register",
        "fleet.coordinators",
        "fleet.advertise",
    }
    cd = tmp_path / "cd.toml"
    cd.write_text(
        dump_config(
            {
                "drone": {"id": "cd0", "role": "cd"},
                "store": {"uri": "sqlite:cd0.sqlite"},
                "mission": {"fire": "paradise", "groundmap": str(tmp_path)},
                "fleet": {"peers": "registry", "base_station": "10.0.0.1:50051"},
                "logging": {"state_dir": str(tmp_path / "state")},
            }
        )
    )
    cfg = load_config(cd)
    # A registry CD joins the fleet the registry lists, kept in its state folder.
    assert cfg.to_cd_config().fleet_file == str(tmp_path / "state" / "cd0.registry-fleet.json")
