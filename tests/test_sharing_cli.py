"""The sharing commands refuse what they cannot use, naming it, with exit code 2: a --share URL
that is not tcp://HOST:PORT or whose port is taken, a station URL likewise, a missing log, a
file that is not an LCM event log."""

import socket

import pytest

from hexdrake.cli import main


@pytest.mark.timeout(120)
def test_refusals(tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = f"tcp://127.0.0.1:{s.getsockname()[1]}"
        explore = ["explore", "--scenario", "tiny", "--fidelity", "kinematic", "--quiet"]
        assert main([*explore, "--share", busy]) == 2
        assert "Address already in use" in capsys.readouterr().err
    for url in ("http://127.0.0.1:5570", "tcp://127.0.0.1"):
        assert main([*explore, "--share", url]) == 2
        assert "expected a URL tcp://HOST:PORT" in capsys.readouterr().err
        assert main(["operator", "--connect", url]) == 2
        assert "expected a URL tcp://HOST:PORT" in capsys.readouterr().err
    assert main(["replay", str(tmp_path / "none.lcmlog")]) == 2
    assert "no such file" in capsys.readouterr().err
    junk = tmp_path / "junk.lcmlog"
    junk.write_bytes(b"not an event log " * 20)
    assert main(["replay", str(junk)]) == 2
    assert "not an LCM event log" in capsys.readouterr().err
    assert main(["operator", "--log", str(junk)]) == 2
    assert "not an LCM event log" in capsys.readouterr().err


@pytest.mark.timeout(30)
def test_explore_log_into_a_missing_folder_is_refused_and_creates_nothing(tmp_path, capsys):
    missing = tmp_path / "no" / "such" / "run.lcmlog"
    assert main(["explore", "--scenario", "tiny", "--log", str(missing), "--quiet"]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "no").exists()
    assert main(["explore", "--scenario", "tiny", "--log", str(tmp_path), "--quiet"]) == 2
    assert "a folder; give a file name" in capsys.readouterr().err


@pytest.mark.timeout(30)
def test_replay_of_a_robot_the_log_does_not_have_names_the_robots_it_has(tmp_path, capsys):
    import lcm

    path = tmp_path / "team.lcmlog"
    log = lcm.EventLog(str(path), "w", overwrite=True)
    for k, ch in enumerate(("alpha/pose", "beta/pose", "alpha/status")):
        log.write_event(1000 * k, ch, b"\x00" * 8)
    log.close()
    assert main(["replay", str(path), "--robot", "gamma"]) == 2
    err = capsys.readouterr().err
    assert "no channel of robot 'gamma'" in err and "robots: alpha, beta" in err
    assert len(err.strip().splitlines()) == 1  # one line, not one per message
