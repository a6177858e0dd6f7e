"""``python -m jugglelib keys`` and ``serve``: clear errors and exit codes, never a traceback."""

import stat
import subprocess
import sys

import pytest

from jugglelib import cli
from jugglelib.robot import keys
from jugglelib.robot.local import LocalServer


def test_keys_init_makes_a_server_key_a_client_key_and_an_allow_list(tmp_path, capsys):
    assert cli.main(["keys", "init", str(tmp_path / "k")]) == 0
    folder = tmp_path / "k"
    for name in ("server", "client"):
        files = keys.key_files(folder, name)
        public, secret = files.public, files.secret
        assert keys.load_public(public) == keys.load_secret(secret)[0]
        assert stat.S_IMODE(secret.stat().st_mode) == 0o600 and stat.S_IMODE(public.stat().st_mode) == 0o644
    assert [p.name for p in keys.check_allow_list(folder / "allowed")] == ["client.key"]
    assert "serve --sim --keys" in capsys.readouterr().out
    assert cli.main(["keys", "new", str(folder), "alice", "--allow"]) == 0
    assert [p.name for p in keys.check_allow_list(folder / "allowed")] == ["alice.key", "client.key"]
    assert keys.load_public(folder / "allowed" / "alice.key") == keys.load_public(folder / "alice.key")


def test_keys_refuse_to_overwrite_and_bad_names(tmp_path, capsys):
    assert cli.main(["keys", "init", str(tmp_path)]) == 0
    before = (tmp_path / "server.key").read_text()
    assert cli.main(["keys", "init", str(tmp_path)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert (tmp_path / "server.key").read_text() == before
    assert cli.main(["keys", "new", str(tmp_path), "../evil"]) == 2
    assert "key name" in capsys.readouterr().err


def test_key_files_are_checked(tmp_path):
    (tmp_path / "junk.key").write_text("not a certificate")
    with pytest.raises(keys.KeyFileError, match="junk.key"):
        keys.load_public(tmp_path / "junk.key")
    files = keys.generate(tmp_path, "x")
    with pytest.raises(keys.KeyFileError, match="no secret key"):
        keys.load_secret(files.public)
    (tmp_path / "empty").mkdir()
    with pytest.raises(keys.KeyFileError, match="holds no public key files"):
        keys.check_allow_list(tmp_path / "empty")


@pytest.mark.parametrize(
    "args, message",
    [
        (["serve", "--sim"], "needs CURVE keys"),
        (["serve", "--sim", "--insecure", "--bind", "tcp://0.0.0.0:5555"], "only allowed on loopback"),
        (["serve", "--sim", "--keys", "/nonexistent"], "does not exist"),
        (["serve", "--sim", "--insecure", "--keys", "/k"], "cannot be combined"),
        (["serve", "--backend", "nomodule", "--insecure"], "MODULE:FACTORY"),
        (["serve", "--backend", "json:loads", "--insecure"], "loads() missing"),
    ],
)
def test_bad_serve_settings_exit_2_with_one_clear_line(args, message, capsys):
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


@pytest.mark.parametrize(
    "args, message",
    [
        (["serve", "--fast"], "one of the arguments --sim --backend is required"),
        (["serve", "--sim", "--insecure", "--lease-ttl", "0"], "expected a finite number > 0"),
        (["serve", "--sim", "--speed", "fast"], "expected a number > 0"),
    ],
)
def test_bad_serve_arguments_exit_2_with_usage(args, message, capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(args)
    assert info.value.code == 2 and message in capsys.readouterr().err


def test_the_real_command_line_gives_no_traceback():
    done = subprocess.run(
        [sys.executable, "-m", "jugglelib", "serve", "--sim", "--keys", "/nonexistent"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2 and "does not exist" in done.stderr and "Traceback" not in done.stderr


def test_a_taken_port_is_a_clear_error(tmp_path):
    with LocalServer(fast=True) as server:
        args = ["serve", "--sim", "--fast", "--keys", str(server.keys), "--bind", server.endpoint]
        done = subprocess.run(
            [sys.executable, "-m", "jugglelib", *args], capture_output=True, text=True, timeout=60
        )
    assert done.returncode == 1
    assert "cannot bind" in done.stderr and "Traceback" not in done.stderr


def test_an_unexpected_error_keeps_its_traceback_and_debug_shows_expected_ones(monkeypatch, capsys):
    """Only jugglelib's expected errors become one line; a bug (here a ZeroDivisionError) raises."""
    from jugglelib.cli import robot as robot_cli

    def broken(args):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(robot_cli, "_keys", broken)
    with pytest.raises(ZeroDivisionError):
        cli.main(["keys", "init", "/nonexistent/k"])
    with pytest.raises(ValueError, match="needs CURVE keys"):
        cli.main(["--debug", "serve", "--sim"])


def test_the_ready_line_names_the_servers_public_key_and_never_its_secret():
    """A client copies server_public_key from the ready line; a secret there would be a leak."""
    with LocalServer(fast=True) as server:
        ready = dict(server.ready)
        public = keys.load_public(keys.key_files(server.keys, keys.SERVER_NAME).public).decode("ascii")
        secret = keys.load_secret(keys.key_files(server.keys, keys.SERVER_NAME).secret)[1].decode("ascii")
    assert ready["server_public_key"] == public
    assert secret not in str(ready)
