"""Configuration as data and the `sitl` command line: overrides, clear errors, exit status."""

import subprocess
import sys

import pytest

from sitl.runtime.config import Config, ConfigError, load_config, to_toml


def sitl(*args, timeout=60, stdin=subprocess.DEVNULL):
    """The real command line, in its own process: exit status and both streams."""
    return subprocess.run([sys.executable, "-m", "sitl", *args], capture_output=True, text=True,
                          timeout=timeout, stdin=stdin)


def sitl_main(capsys, *args):
    """The same command line through ``sitl.runtime.cli.main`` in this process: (status, stderr lines).

    For the many usage and configuration errors, which are refused before
    anything starts; one of them (and the happy paths) runs as a real process.
    """
    from sitl.runtime.cli import main

    status = main(list(args))
    return status, capsys.readouterr().err.strip().splitlines()


def test_the_printed_configuration_loads_back_identically(tmp_path):
    out = sitl("--print-config")
    assert out.returncode == 0, out.stderr
    path = tmp_path / "full.toml"
    path.write_text(out.stdout)
    assert load_config(path) == Config()
    assert "[guidance]" in out.stdout and "takeoff_height_mm = 3000.0" in out.stdout


def test_command_line_flags_override_the_file(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[dsp]\nperiod_ms = 40\nbuffer_capacity = 8\n[sim]\nmodel = 'primitive'\n")
    out = sitl("--config", str(path), "--period", "20", "--seed", "7", "--print-config")
    assert out.returncode == 0, out.stderr
    config_text = out.stdout
    assert "period_ms = 20" in config_text and "buffer_capacity = 8" in config_text
    assert 'model = "primitive"' in config_text and "seed = 7" in config_text


@pytest.mark.parametrize("content, expected", [
    ("[dsp]\nbufer_capacity = 4\n", "[dsp] unknown key 'bufer_capacity'; allowed keys: buffer_capacity"),
    ("[model]\nk1 = -0.5\n", "[model] k1 must be a finite number > 0, got -0.5"),
    ("[dsp]\nperiod_ms = 'fast'\n", "[dsp] period_ms = 'fast': expected an integer"),
    ("[dsp]\nbuffer_capacity = 0\n", "buffer_capacity must be an integer in 1..255, got 0"),
    ("[control]\nq = [1, 2]\n", "q needs 11 weights"),
    ("[control]\nkappa = 'magic'\n", "kappa must be one of ('exact', 'table', 'lin'), got 'magic'"),
    ("[weather]\nspeed = 3\n", "unknown section [weather]; allowed sections: sim, dsp"),
    ("[dsp\nperiod_ms = 1\n", "not valid TOML"),
    ("[plant]\nE3 = 0\n", "[plant] E3 must be a finite factor > 0 (1: as designed), got 0"),
    ("[plant]\nmass = 1.1\n", "[plant] unknown key 'mass'; allowed keys: k1, k2"),
])
def test_a_bad_configuration_exits_2_naming_key_value_and_what_is_allowed(tmp_path, capsys, content, expected):
    path = tmp_path / "bad.toml"
    path.write_text(content)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert expected in str(info.value)
    status, err = sitl_main(capsys, "--config", str(path), "--duration", "1")
    assert status == 2 and len(err) == 1
    assert err[0].startswith("sitl: ") and expected in err[0]


def test_a_bad_configuration_in_the_real_process_is_one_line_and_exit_2(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[dsp]\nbufer_capacity = 4\n")
    out = sitl("--config", str(path), "--duration", "1")
    assert out.returncode == 2 and "Traceback" not in out.stderr
    [line] = out.stderr.strip().splitlines()
    assert line.startswith(f"sitl: {path}: [dsp] unknown key 'bufer_capacity'; allowed keys: buffer_capacity")


def test_a_missing_configuration_file_exits_2(tmp_path, capsys):
    status, err = sitl_main(capsys, "--config", str(tmp_path / "nowhere.toml"))
    assert status == 2 and len(err) == 1 and "cannot read configuration file" in err[0]


@pytest.mark.parametrize("args, expected", [
    (["--home", "95", "0", "0"], "--home: home latitude 95.0 deg is not within [-89, 89]"),
    (["--id", "0"], "--id 0: a robot id is 1..255"),
    (["--period", "0"], "period_ms must be an integer in 1..1000, got 0"),
    (["--speedup", "-3"], "speedup must be 0 (lockstep) or a factor up to 10000"),
])
def test_bad_flags_exit_2_with_one_clear_line(capsys, args, expected):
    status, err = sitl_main(capsys, *args, "--duration", "1")
    assert status == 2 and len(err) == 1 and expected in err[0]


def test_sitl_runs_for_a_duration_in_lockstep_and_reports():
    out = sitl("--speedup", "0", "--duration", "30", "--model", "primitive")
    assert out.returncode == 0, out.stderr
    assert "600 steps, 30.00 s simulated" in out.stderr and "duration 30 s reached" in out.stderr


def test_config_overrides_are_validated_like_the_file():
    with pytest.raises(ConfigError, match=r"command line: \[guidance\] takeoff_height_mm"):
        Config().override("guidance", takeoff_height_mm=-1.0)
    assert to_toml(Config().override("sim", seed=3)).count("seed = 3") == 1


def test_starting_the_simulator_never_imports_python_control_or_matplotlib():
    code = ("import sys; import sitl.runtime.cli, protocol.dsp.transport, protocol.mavlink.transport, sitl.runtime.recording;"
            "from sitl.runtime.config import Config; from sitl.runtime.simulation import build_vehicle; from model.units import Home;"
            "v = build_vehicle(Config().override('control', kappa='table'), home=Home(37.4, -6.0)); v.step();"
            "print(sorted(m for m in ('control', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
