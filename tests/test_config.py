"""One place resolves the daemon's options: flag > QUADFDI_* environment > TOML file > default."""

from __future__ import annotations

import io
import threading
from pathlib import Path

import pytest
from click.testing import CliRunner

from quadfdi.core.errors import QuadfdiError
from quadfdi.core.profile import AltitudeSource
from quadfdi.daemon.cli import main
from quadfdi.daemon.config import OPTIONS, ConfigError, DaemonConfig, Origin, check_file, resolve
from quadfdi.daemon.sd_notify import Notifier
from quadfdi.daemon.service import run_daemon


def test_every_option_is_a_config_field() -> None:
    assert [o.name for o in OPTIONS] == list(DaemonConfig.__dataclass_fields__)


def test_precedence_flag_env_file_default(tmp_path: Path) -> None:
    path = tmp_path / "q.toml"
    path.write_text('listen = "udpin:127.0.0.1:1"\nrepeat_s = 10\nresidual_hz = 1\n', encoding="utf-8")
    env = {"QUADFDI_REPEAT_S": "20", "QUADFDI_RESIDUAL_HZ": "3"}
    cfg, origins = resolve({"residual_hz": 4.0, "listen": None}, path, env)
    assert (cfg.residual_hz, origins["residual_hz"]) == (4.0, Origin.FLAG)
    assert (cfg.repeat_s, origins["repeat_s"]) == (20.0, Origin.ENV)
    assert (cfg.listen, origins["listen"]) == ("udpin:127.0.0.1:1", Origin.FILE)
    assert (cfg.gap_s, origins["gap_s"]) == (None, Origin.DEFAULT)  # not set: the vehicle profile's


def test_daemon_table_env_lists_and_enums(tmp_path: Path) -> None:
    path = tmp_path / "q.toml"
    path.write_text('[daemon]\naltitude = "local_position_ned"\nreply = false\n', encoding="utf-8")
    cfg, _ = resolve({}, path, {"QUADFDI_ALERTS": "udpout:10.0.0.1:14550, udpout:10.0.0.2:14550"})
    assert cfg.altitude is AltitudeSource.LOCAL_POSITION_NED and cfg.reply is False
    assert cfg.alerts == ("udpout:10.0.0.1:14550", "udpout:10.0.0.2:14550")


@pytest.mark.parametrize(("text", "problem"), [
    ("bogus = 1", "unknown option 'bogus'"),
    ("repeat_s = 0.5", "repeat_s = 0.5: must be a number in 1..86400"),
    ('repeat_s = "soon"', "repeat_s = 'soon'"),
    ("listen = 14550", "listen = 14550: must be a non-empty string"),
    ('altitude = "baro"', "must be one of altitude, global_position_int, local_position_ned, vfr_hud"),
    ("reply = 3", "reply = 3: must be true or false"),
    ("listen = [", "not valid TOML"),
])
def test_bad_file_values_are_one_line_each(tmp_path: Path, text: str, problem: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text + "\n", encoding="utf-8")
    problems = check_file(path)
    assert len(problems) == 1 and problem in problems[0] and str(path) in problems[0]
    with pytest.raises(ConfigError, match="bad.toml"):
        resolve({}, path, {})


def test_bad_env_value_names_the_variable() -> None:
    with pytest.raises(ConfigError, match="QUADFDI_GAP_S"):
        resolve({}, None, {"QUADFDI_GAP_S": "-1"})


def test_config_show_and_check_commands(tmp_path: Path) -> None:
    good, bad = tmp_path / "good.toml", tmp_path / "bad.toml"
    good.write_text("repeat_s = 12\n", encoding="utf-8")
    bad.write_text("repeat_s = -1\nfoo = 2\n", encoding="utf-8")
    runner = CliRunner()
    shown = runner.invoke(main, ["config", "show", "--config", str(good), "--gap-s", "2"],
                          env={"QUADFDI_STALE_S": "3"})
    assert shown.exit_code == 0, shown.output
    lines = {line.split("=")[0].strip(): line for line in shown.output.splitlines()}
    assert lines["repeat_s"].endswith("# file") and "12.0" in lines["repeat_s"]
    assert lines["gap_s"].endswith("# flag") and lines["stale_s"].endswith("# env")
    assert lines["listen"].endswith("# default")
    checked = runner.invoke(main, ["config", "check", str(bad)])
    assert checked.exit_code == 2 and len(checked.output.strip().splitlines()) == 2
    assert runner.invoke(main, ["config", "check", str(good)]).exit_code == 0
    usage = runner.invoke(main, ["daemon", "--config", str(bad)])
    assert usage.exit_code == 2 and "quadfdi: error: config" in usage.output


def test_config_show_output_is_a_valid_config_file(tmp_path: Path) -> None:
    shown = CliRunner().invoke(main, ["config", "show", "--repeat-s", "7"], env={})
    path = tmp_path / "shown.toml"
    path.write_text(shown.output, encoding="utf-8")
    assert check_file(path) == []
    cfg, _ = resolve({}, path, {})
    assert cfg.repeat_s == 7.0 and cfg == resolve({"repeat_s": 7.0}, None, {})[0]


def test_rotation_needs_a_log_directory() -> None:
    with pytest.raises(ConfigError, match="give mcap as DIR/"):
        resolve({"mcap_max_mb": 5.0}, None, {})
    with pytest.raises(ConfigError, match="give mcap as DIR/"):
        resolve({"mcap_max_mb": 5.0, "mcap": "run.mcap"}, None, {})
    assert resolve({"mcap_max_mb": 5.0, "mcap": "logs/"}, None, {})[0].mcap == "logs/"


def _daemon_refusal(path: Path) -> str | None:
    """What the daemon says when it refuses to start with this config file (None: it started; it is
    stopped at once)."""
    stop = threading.Event()
    stop.set()
    try:
        run_daemon(resolve({}, path, {})[0], stop=stop, out=io.StringIO(), err=io.StringIO(), notifier=Notifier({}))
    except QuadfdiError as exc:
        return str(exc)
    return None


LISTEN = 'listen = "udpin:127.0.0.1:0"\n'


@pytest.mark.parametrize(("text", "problem"), [
    ('alerts = ["tcp:127.0.0.1:5760"]', "alerts = 'tcp:127.0.0.1:5760': alerts go out to a ground station"),
    ('alerts = ["udpin:0.0.0.0:14551"]', "alerts = 'udpin:0.0.0.0:14551': alerts go out to a ground station"),
    ('alerts = ["udpout:127.0.0.1:99999"]', "alerts = 'udpout:127.0.0.1:99999': expected udpout:HOST:PORT, PORT 1-"),
    ('listen = "udpin:127.0.0.1:99999"', "listen = 'udpin:127.0.0.1:99999': expected udpin:HOST:PORT, PORT 0-65535"),
    ('listen = "tcp:127.0.0.1:99999"', "listen = 'tcp:127.0.0.1:99999': expected tcp:HOST:PORT, PORT 1-65535"),
    ('listen = "udpout:localhost"', "listen = 'udpout:localhost': expected udpin:HOST:PORT"),
    ("mcap_max_mb = 5", "give mcap as DIR/"),
    ('mcap_max_h = 1\nmcap = "run.mcap"', "give mcap as DIR/"),
    ("require_signed = true", "require_signed needs a signing_key"),
])
def test_config_check_refuses_what_the_daemon_refuses(tmp_path: Path, text: str, problem: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(("" if text.startswith("listen") else LISTEN) + text + "\n", encoding="utf-8")
    problems = check_file(path)
    assert len(problems) == 1 and problem in problems[0] and str(path) in problems[0]
    assert _daemon_refusal(path) == problems[0]  # the same check, the same words
    checked = CliRunner().invoke(main, ["config", "check", str(path)])
    assert checked.exit_code == 2 and checked.output == problems[0] + "\n"


def test_config_check_and_the_daemon_accept_the_same_good_file(tmp_path: Path) -> None:
    path = tmp_path / "good.toml"
    path.write_text(LISTEN + f'alerts = ["udpout:127.0.0.1:14551"]\nmcap = "{tmp_path}/logs/"\nmcap_max_mb = 5\n',
                    encoding="utf-8")
    assert check_file(path) == [] and _daemon_refusal(path) is None


def test_a_problem_of_the_values_together_names_where_the_value_came_from(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="^--mcap-max-h: mcap_max_mb / mcap_max_h rotate"):
        resolve({"mcap_max_h": 1.0}, None, {})
    with pytest.raises(ConfigError, match="^QUADFDI_ALERTS: alerts = 'udpin:1.2.3.4:5': alerts go out"):
        resolve({}, None, {"QUADFDI_ALERTS": "udpin:1.2.3.4:5"})
    with pytest.raises(ConfigError, match="^listen = 'udp:x': .* \\(and 1 more\\)$"):
        DaemonConfig.defaults(listen="udp:x", alerts=["tcp:1.2.3.4:5"])


def test_config_check_reads_the_vehicle_profile_it_names(tmp_path: Path) -> None:
    missing = tmp_path / "gone.toml"
    path = tmp_path / "c.toml"
    path.write_text(LISTEN + f'profile = "{missing}"\n', encoding="utf-8")
    assert check_file(path) == [f"config {path}: profile: {missing}: no such file"]
    missing.write_text('frame = "hexa"\n')
    (problem,) = check_file(path)
    assert problem.startswith(f"config {path}: profile: {missing}: frame must be one of plus")
    assert _daemon_refusal(path) is not None  # the daemon refuses it too
    missing.write_text('frame = "x"\n')
    assert check_file(path) == []
