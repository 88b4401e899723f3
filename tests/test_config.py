"""Site and job configuration: shipped files load, every kind of error is located."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from daemon.config import (
    DEFAULT_SITE_PATH,
    JOBS_DIR,
    BusProtocol,
    TickClock,
    default_site,
    default_site_data,
    default_site_text,
    load_site,
    parse_site,
)
from daemon.config_job import (
    ChenConfig,
    ContourConfig,
    NoObserverConfig,
    SmdobConfig,
    StepConfig,
    load_job,
    parse_job,
)
from drivers.config import DEFAULT_DRIVES, DriveRole
from hilcore.errors import BusBudgetError, ConfigError
from hilcore.expressions import ExpressionError, evaluate_expression
from smdob.kinematics import Elbow
from smdob.observers import GainLaw
from smdob_hil.site import load_site as load_site_with_emulator

REPO = Path(__file__).resolve().parent.parent
SHIPPED_JOBS = sorted(JOBS_DIR.glob("*.yaml"))
EXPECTED_JOBS = {
    "step_nominal",
    "step_chen_0.05",
    "step_chen_0.10",
    "step_smdob_fixed",
    "step_smdob_adaptive",
    "step_smdob_popular",
    "contour_nominal",
    "contour_smdob_fixed",
    "contour_smdob_adaptive",
    "contour_chen_0.10",
    "long_step_smdob_adaptive",
    "long_step_smdob_popular",
    "hold",
}


def site_data() -> dict[str, Any]:
    return default_site_data()


def job_data() -> dict[str, Any]:
    data = yaml.safe_load((JOBS_DIR / "step_smdob_adaptive.yaml").read_text())
    assert isinstance(data, dict)
    return data


def assert_located(
    exc: ConfigError, file: str, key: str, value_part: str, expected_part: str
) -> None:
    text = str(exc)
    assert exc.file == file
    assert exc.key == key
    assert value_part in repr(exc.value), (value_part, exc.value)
    assert expected_part in exc.expected, (expected_part, exc.expected)
    assert file in text
    assert key in text
    assert expected_part in text


# --- shipped files ---------------------------------------------------------------------


def test_default_site_file_is_the_embedded_default() -> None:
    assert DEFAULT_SITE_PATH.is_file()
    assert default_site_text() == DEFAULT_SITE_PATH.read_text(encoding="utf-8")  # package data
    from_file = load_site(DEFAULT_SITE_PATH)
    assert from_file == default_site()
    assert load_site(None) == default_site()
    assert from_file.file == str(DEFAULT_SITE_PATH)
    assert default_site().file == "<embedded default site>"


def test_default_site_is_package_data(tmp_path: Path) -> None:
    """A wheel of the project carries the default site as daemon/site.yaml (built from a
    copy of the sources, so that the build leaves nothing in the tree)."""
    import shutil
    import zipfile

    source = tmp_path / "src"
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, source / name)
    skip = shutil.ignore_patterns("__pycache__", "*.egg-info")
    for package in ("hilcore", "smdob", "drivers", "sim_bus", "daemon", "smdob_hil", "configs"):
        shutil.copytree(REPO / package, source / package, symlinks=True, ignore=skip)
    subprocess.run(
        [
            *(sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps"),
            *("--no-build-isolation", "-w", str(tmp_path), str(source)),
        ],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("*.whl")
    with zipfile.ZipFile(wheel) as zf:
        packaged = zf.read("daemon/site.yaml").decode("utf-8")
    assert packaged == DEFAULT_SITE_PATH.read_text(encoding="utf-8")


def test_default_site_contents() -> None:
    site = default_site()
    assert site.bus_protocol is BusProtocol.CIA402
    assert site.bus.interface == "virtual"
    assert site.tick.clock is TickClock.LOCKSTEP
    assert [n.node_id for n in site.nodes] == [1, 2, 3]
    assert site.nodes == DEFAULT_DRIVES  # the drivers' contract defaults
    assert site.spin_drive.spin_velocity_rad_s == pytest.approx(20 * math.pi)
    assert site.tick.period_s == pytest.approx(1e-3)
    assert site.tick.actuation_delay_samples == 1
    assert site.control_socket.mode == 0o660


def test_vcan0_site() -> None:
    site = load_site(REPO / "configs" / "site-vcan0.yaml")
    default = default_site()
    assert site.bus.interface == "socketcan"
    assert site.bus.channel == "vcan0"
    assert site.tick.clock is TickClock.REALTIME
    assert site.nodes == default.nodes
    assert site.realtime.sched_fifo_priority == 80
    assert site.control_socket.group == "smdob"


def test_every_expected_job_is_shipped() -> None:
    assert {p.stem for p in SHIPPED_JOBS} == EXPECTED_JOBS


@pytest.mark.parametrize("path", SHIPPED_JOBS, ids=lambda p: p.stem)
def test_shipped_job_loads(path: Path) -> None:
    job = load_job(path, default_site())
    assert job.name == path.stem
    assert job.controller.k0 == (10.0, 10.0)
    assert job.controller.k1 == (0.02, 0.06)
    assert job.controller.velocity_filter_cutoff_rad_s == 200.0
    assert job.duration_s <= default_site().job_limits.max_duration_s


def test_paper_parameters_in_job_files() -> None:
    site = default_site()
    step = load_job(JOBS_DIR / "step_smdob_fixed.yaml", site)
    assert isinstance(step.trajectory, StepConfig)
    assert step.trajectory.q0_rad == pytest.approx((-math.pi / 2, 0.0))
    assert step.trajectory.q_target_rad == pytest.approx((-math.pi / 2 + 1, 1.0))
    assert step.duration_s == 5.0
    assert isinstance(step.observer, SmdobConfig)
    assert step.observer.gains is GainLaw.FIXED
    assert step.observer.ks == (0.24, 0.18)
    assert step.observer.poles == (-30.0, -30.0, -30.0)
    assert step.observer.q_scale == 1000.0
    assert step.observer.omega0_rad_s == pytest.approx(20 * math.pi)
    assert step.observer.prediction is True

    adaptive = load_job(JOBS_DIR / "step_smdob_adaptive.yaml", site).observer
    assert isinstance(adaptive, SmdobConfig)
    assert adaptive.gains is GainLaw.ADAPTIVE
    assert adaptive.ks0 == (0.0, 0.0)
    assert adaptive.lam == (10.0, 10.0)
    assert adaptive.eta == (0.12, 0.12)
    assert adaptive.mu == (0.15, 0.05)

    popular = load_job(JOBS_DIR / "long_step_smdob_popular.yaml", site)
    assert isinstance(popular.observer, SmdobConfig)
    assert popular.observer.gains is GainLaw.POPULAR
    assert popular.duration_s == 20.0

    for kc in ("0.05", "0.10"):
        chen = load_job(JOBS_DIR / f"step_chen_{kc}.yaml", site).observer
        assert isinstance(chen, ChenConfig)
        assert chen.kc == float(kc)
        assert chen.joint == 2

    contour = load_job(JOBS_DIR / "contour_smdob_fixed.yaml", site)
    assert isinstance(contour.trajectory, ContourConfig)
    c = contour.trajectory
    assert (c.x0_m, c.y0_m, c.ell_m) == (0.08, -0.08, 0.05)
    assert c.theta_rate_rad_s == -1.278
    assert c.theta0_rad == pytest.approx(3 * math.pi / 2)
    assert c.elbow is Elbow.Q2_POSITIVE
    assert contour.duration_s == pytest.approx(2 * math.pi / 1.278)
    assert isinstance(load_job(JOBS_DIR / "step_nominal.yaml", site).observer, NoObserverConfig)


def test_observer_parameters_bridge() -> None:
    site = default_site()
    observer = load_job(JOBS_DIR / "step_smdob_adaptive.yaml", site).observer
    assert isinstance(observer, SmdobConfig)
    params = observer.parameters(site.tick.period_s, site.tick.actuation_delay_samples)
    assert params.gain_law is GainLaw.ADAPTIVE
    assert params.mu == (0.15, 0.05)
    assert params.delay_samples == 1
    assert params.period_s == pytest.approx(1e-3)


# --- expressions -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("-pi/2 + 1", -math.pi / 2 + 1),
        ("2*pi/1.278", 2 * math.pi / 1.278),
        ("(1 + 2) * -3", -9.0),
        ("3*pi/2", 1.5 * math.pi),
        ("1e3", 1000.0),
        ("+4", 4.0),
    ],
)
def test_expression_values(text: str, value: float) -> None:
    assert evaluate_expression(text) == pytest.approx(value)


@pytest.mark.parametrize(
    "text",
    [
        "__import__('os')",
        "pi ** 2",
        "abs(-1)",
        "e",
        "x.real",
        "1/0",
        "[1]",
        "1 if 1 else 2",
        "'a'",
        "True + 1",
        "",
        "1 +",
        "9" * 400,
    ],
)
def test_expression_rejects(text: str) -> None:
    with pytest.raises(ExpressionError):
        evaluate_expression(text)


def test_bad_expression_is_located() -> None:
    data = job_data()
    data["duration_s"] = "pi ** 2"
    with pytest.raises(ConfigError) as info:
        parse_job(data, "job.yaml", default_site())
    assert_located(info.value, "job.yaml", "duration_s", "pi ** 2", "arithmetic expression")


def test_expression_range_error_shows_written_text() -> None:
    data = job_data()
    data["duration_s"] = "-pi"
    with pytest.raises(ConfigError) as info:
        parse_job(data, "job.yaml", default_site())
    assert_located(info.value, "job.yaml", "duration_s", "'-pi'", "a number > 0.0 in s")
    assert info.value.value == "-pi"  # as written
    assert "('-pi' is -3.14159)" in info.value.expected  # and what it came to


def test_a_word_for_a_number_is_shown_as_written() -> None:
    data = job_data()
    data["controller"]["k0"] = ["ten", 10]
    with pytest.raises(ConfigError) as info:
        parse_job(data, "job.yaml", default_site())
    exc = info.value
    assert_located(exc, "job.yaml", "controller.k0[0]", "'ten'", "arithmetic expression")
    assert str(exc).startswith("job.yaml: controller.k0[0] = 'ten': expected a number or an")
    assert "unknown name 'ten'" in exc.expected


# --- site errors -----------------------------------------------------------------------


def parse_site_error(data: dict[str, Any]) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        parse_site(data, "site.yaml")
    return info.value


def test_site_missing_key() -> None:
    data = site_data()
    del data["tick"]["rate_hz"]
    assert_located(parse_site_error(data), "site.yaml", "tick.rate_hz", "None", "present")


def test_site_wrong_type() -> None:
    data = site_data()
    data["tick"]["rate_hz"] = [1000]
    assert_located(parse_site_error(data), "site.yaml", "tick.rate_hz", "[1000]", "a number")


def test_site_out_of_range() -> None:
    data = site_data()
    data["nodes"][1]["node_id"] = 200
    assert_located(parse_site_error(data), "site.yaml", "nodes[1].node_id", "200", "<= 127")


def test_site_unknown_key() -> None:
    data = site_data()
    data["tick"]["rate"] = 500
    assert_located(parse_site_error(data), "site.yaml", "tick.rate", "500", "no such key")


def test_site_unknown_top_level_key() -> None:
    data = site_data()
    data["nodez"] = []
    assert_located(parse_site_error(data), "site.yaml", "nodez", "[]", "no such key")


def test_site_bad_enum() -> None:
    data = site_data()
    data["tick"]["clock"] = "wallclock"
    exc = parse_site_error(data)
    assert_located(exc, "site.yaml", "tick.clock", "wallclock", "'realtime'")
    assert "'lockstep'" in exc.expected


def test_site_unknown_bus_interface() -> None:
    data = site_data()
    data["bus"]["interface"] = "virtul"
    exc = parse_site_error(data)
    assert_located(exc, "site.yaml", "bus.interface", "virtul", "did you mean 'virtual'?")


def test_site_misspelled_key_is_unknown_not_missing() -> None:
    data = site_data()
    data["tick"]["rate_hzz"] = data["tick"].pop("rate_hz")
    exc = parse_site_error(data)
    assert_located(exc, "site.yaml", "tick.rate_hzz", "1000", "did you mean 'rate_hz'?")


def test_site_file_key_is_not_a_setting() -> None:
    data = site_data()
    data["file"] = "other.yaml"
    assert_located(parse_site_error(data), "site.yaml", "file", "other.yaml", "no such key")


def test_site_actuation_delay_up_to_two_samples() -> None:
    data = site_data()
    data["tick"]["actuation_delay_samples"] = 2
    assert parse_site(data, "site.yaml").tick.actuation_delay_samples == 2
    data["tick"]["actuation_delay_samples"] = 3
    assert_located(parse_site_error(data), "site.yaml", "tick.actuation_delay_samples", "3", "<= 2")


def test_site_bad_protocol_enum() -> None:
    data = site_data()
    data["bus"]["protocol"] = "ethercat"
    assert_located(parse_site_error(data), "site.yaml", "bus.protocol", "ethercat", "'cia402'")


def test_site_duplicate_node_id() -> None:
    data = site_data()
    data["nodes"][2]["node_id"] = 1
    assert_located(parse_site_error(data), "site.yaml", "nodes[2].node_id", "1", "used once")


def test_site_needs_two_joints_and_a_spin_drive() -> None:
    data = site_data()
    data["nodes"][2]["role"] = DriveRole.JOINT_TORQUE.value
    del data["nodes"][2]["spin_velocity_rad_s"]
    assert_located(parse_site_error(data), "site.yaml", "nodes", "spin3", "two joint_torque")


def test_site_torque_limit_multiple_of_rated() -> None:
    data = site_data()
    data["nodes"][0]["max_torque_nm"] = 6.0
    assert_located(
        parse_site_error(data), "site.yaml", "nodes[0].max_torque_nm", "6.0", "x rated_torque_nm"
    )


def test_site_master_node_id_collides() -> None:
    data = site_data()
    data["protocol"]["master_node_id"] = 2
    assert_located(
        parse_site_error(data), "site.yaml", "protocol.master_node_id", "2", "not used by drive"
    )


def test_site_rpdo_timeout_shorter_than_two_ticks() -> None:
    data = site_data()
    data["tick"]["rate_hz"] = 100
    data["protocol"]["rpdo_timeout_ms"] = 15
    assert_located(
        parse_site_error(data), "site.yaml", "protocol.rpdo_timeout_ms", "15", "2 tick periods"
    )


def test_site_bus_budget() -> None:
    data = site_data()
    data["tick"]["rate_hz"] = 1200
    exc = parse_site_error(data)
    assert isinstance(exc, BusBudgetError)
    # 775 µs worst case per tick (765 µs + the SYNC's counter byte, sync_counter_echo)
    assert_located(exc, "site.yaml", "tick.rate_hz", "1200", "at most 1032 Hz")


def test_site_socket_mode_must_be_quoted_octal() -> None:
    data = site_data()
    data["control_socket"]["mode"] = 432
    assert_located(
        parse_site_error(data), "site.yaml", "control_socket.mode", "432", "quoted octal"
    )


def test_site_cpu_affinity_items() -> None:
    data = site_data()
    data["realtime"]["cpu_affinity"] = [0, -1]
    assert_located(
        parse_site_error(data), "site.yaml", "realtime.cpu_affinity[1]", "-1", "CPU number"
    )


def test_site_emulator_section_is_kept_as_a_copy() -> None:
    data = site_data()
    data["emulator"] = {"initial_state": {"q_rad": [1, 2, 3]}}
    site = parse_site(data, "site.yaml")  # the daemon does not read the emulator's section
    assert site.emulator == {"initial_state": {"q_rad": [1, 2, 3]}}
    data["emulator"]["initial_state"]["q_rad"].append(4)  # a deep copy: the site is unaffected
    assert site.emulator["initial_state"] == {"q_rad": [1, 2, 3]}


def test_site_emulator_section_is_validated_when_the_site_loads(tmp_path: Path) -> None:
    text = DEFAULT_SITE_PATH.read_text() + "emulator:\n  faults:\n    - {kind: bus_off, nod: 2}\n"
    path = write(tmp_path, "site.yaml", text)
    with pytest.raises(ConfigError) as info:
        load_site_with_emulator(path)
    exc = info.value
    assert_located(exc, str(path), "emulator.faults[0].nod", "2", "no such key")
    assert "did you mean 'node'?" in exc.expected
    good = write(tmp_path, "good.yaml", DEFAULT_SITE_PATH.read_text() + "emulator: {seed: 3}\n")
    assert load_site_with_emulator(good).emulator == {"seed": 3}


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_yaml_syntax_error_names_file_and_line(tmp_path: Path) -> None:
    text = DEFAULT_SITE_PATH.read_text().replace("  clock: lockstep", "  clock: [lockstep", 1)
    path = write(tmp_path, "broken.yaml", text)
    with pytest.raises(ConfigError) as info:
        load_site(path)
    line = next(i for i, s in enumerate(text.splitlines(), 1) if "[lockstep" in s)
    exc = info.value
    assert exc.file == str(path)
    assert exc.key.startswith("line ")
    assert "valid YAML" in exc.expected
    reported = int(exc.key.split()[1].rstrip(","))
    assert line <= reported <= line + 2  # the parser notices at or just after the bracket


def test_yaml_duplicate_key_is_an_error(tmp_path: Path) -> None:
    text = DEFAULT_SITE_PATH.read_text().replace(
        "  rate_hz: 1000\n", "  rate_hz: 1000\n  rate_hz: 500\n", 1
    )
    path = write(tmp_path, "dup.yaml", text)
    with pytest.raises(ConfigError) as info:
        load_site(path)
    assert info.value.file == str(path)
    assert "duplicate key 'rate_hz'" in info.value.expected


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        load_site(tmp_path / "nope.yaml")
    assert info.value.key == "<file>"


# --- job errors ------------------------------------------------------------------------


def parse_job_error(data: dict[str, Any], site_file: str = "site.yaml") -> ConfigError:
    data_site = site_data()
    site = parse_site(data_site, site_file)
    with pytest.raises(ConfigError) as info:
        parse_job(data, "job.yaml", site)
    return info.value


def test_job_missing_key() -> None:
    data = job_data()
    del data["trajectory"]["q_target"]
    assert_located(parse_job_error(data), "job.yaml", "trajectory.q_target", "None", "present")


def test_job_wrong_type() -> None:
    data = job_data()
    data["controller"]["k0"] = 10
    assert_located(parse_job_error(data), "job.yaml", "controller.k0", "10", "a list of 2")


def test_job_wrong_type_item() -> None:
    data = job_data()
    data["observer"]["mu"] = [0.15, True]
    assert_located(parse_job_error(data), "job.yaml", "observer.mu[1]", "True", "a number")


def test_job_out_of_range() -> None:
    data = job_data()
    data["observer"]["eta"] = [0.12, -0.1]
    assert_located(parse_job_error(data), "job.yaml", "observer.eta[1]", "-0.1", "> 0.0")


def test_job_misspelled_key_is_reported_as_unknown_with_the_right_one() -> None:
    data = job_data()
    data["duraton_s"] = data.pop("duration_s")
    exc = parse_job_error(data)
    assert_located(exc, "job.yaml", "duraton_s", "5", "no such key")
    assert "did you mean 'duration_s'?" in exc.expected  # not: duration_s missing


def test_job_bad_enum_suggests_the_closest_value() -> None:
    data = job_data()
    data["observer"]["gains"] = "adaptiv"
    exc = parse_job_error(data)
    assert_located(exc, "job.yaml", "observer.gains", "adaptiv", "did you mean 'adaptive'?")


def test_job_missing_kind() -> None:
    data = job_data()
    del data["observer"]["kind"]
    exc = parse_job_error(data)
    assert_located(exc, "job.yaml", "observer.kind", "None", "present")
    assert "'smdob'" in exc.expected


def test_job_unknown_key() -> None:
    data = job_data()
    data["observer"]["gamma"] = 1
    assert_located(parse_job_error(data), "job.yaml", "observer.gamma", "1", "no such key")


def test_job_key_of_another_gain_law_is_rejected() -> None:
    data = job_data()
    data["observer"]["gains"] = "fixed"  # fixed gains use ks, not eta/mu/lambda/ks0
    exc = parse_job_error(data)  # the first such key in the file is named
    assert_located(exc, "job.yaml", "observer.ks0", "[0, 0]", "no such key for gains 'fixed'")
    assert "uses ks" in exc.expected


def test_job_bad_enum() -> None:
    data = job_data()
    data["observer"]["gains"] = "auto"
    exc = parse_job_error(data)
    assert_located(exc, "job.yaml", "observer.gains", "auto", "'adaptive'")


def test_job_bad_trajectory_kind() -> None:
    data = job_data()
    data["trajectory"]["kind"] = "circle"
    assert_located(parse_job_error(data), "job.yaml", "trajectory.kind", "circle", "'contour'")


def test_job_positive_poles() -> None:
    data = job_data()
    data["observer"]["poles"] = [-30, -30, 5]
    assert_located(parse_job_error(data), "job.yaml", "observer.poles[2]", "5", "negative")
    data["observer"]["poles"] = "10*pi"  # one number stands for all three
    assert_located(parse_job_error(data), "job.yaml", "observer.poles", "10*pi", "negative")


def test_job_chen_needs_positive_kc() -> None:
    data = job_data()
    data["observer"] = {"kind": "chen", "kc": 0}
    assert_located(parse_job_error(data), "job.yaml", "observer.kc", "0", "> 0.0")


def test_job_target_outside_site_limits_names_both_files() -> None:
    data = job_data()
    data["trajectory"]["q_target"] = [0.0, 3.0]
    exc = parse_job_error(data, site_file="lab-site.yaml")
    assert_located(exc, "job.yaml", "trajectory.q_target[1]", "3.0", "[-2.6, 2.6] rad")
    assert "lab-site.yaml" in exc.expected
    assert "nodes[1].position_min_rad" in exc.expected


def test_job_hold_outside_site_limits() -> None:
    data = job_data()
    data["trajectory"] = {"kind": "hold", "q": ["-pi - 0.1", 0]}
    exc = parse_job_error(data)
    assert_located(exc, "job.yaml", "trajectory.q[0]", "-3.24", "joint1")


def test_job_duration_above_site_maximum() -> None:
    data = job_data()
    data["duration_s"] = 500
    exc = parse_job_error(data, site_file="lab-site.yaml")
    assert_located(exc, "job.yaml", "duration_s", "500", "max_duration_s = 120 s")
    assert "lab-site.yaml" in exc.expected


def test_job_zero_duration() -> None:
    data = job_data()
    data["duration_s"] = 0
    assert_located(parse_job_error(data), "job.yaml", "duration_s", "0", "> 0.0")


def contour_job() -> dict[str, Any]:
    data = yaml.safe_load((JOBS_DIR / "contour_smdob_fixed.yaml").read_text())
    assert isinstance(data, dict)
    return data


def test_job_contour_out_of_reach() -> None:
    data = contour_job()
    data["trajectory"]["ell_m"] = 0.2  # the cardioid reaches 0.4 m from its cusp
    exc = parse_job_error(data)
    assert_located(exc, "job.yaml", "trajectory.ell_m", "0.2", "within reach")
    assert "0.117" in exc.expected
    assert "0.09" in exc.expected


def test_job_contour_inverse_kinematics_outside_limits() -> None:
    data = contour_job()
    site = site_data()
    site["nodes"][1]["position_max_rad"] = 1.5  # the paper's contour needs q2 up to 2.36 rad
    with pytest.raises(ConfigError) as info:
        parse_job(data, "job.yaml", parse_site(site, "narrow.yaml"))
    exc = info.value
    assert exc.file == "job.yaml"
    assert exc.key == "trajectory.elbow"
    assert "q2 = " in str(exc.value)
    assert "narrow.yaml" in exc.expected
    assert "joint2" in exc.expected


def test_job_contour_mirror_elbow_within_default_limits() -> None:
    data = contour_job()
    data["trajectory"]["elbow"] = "q2_negative"
    job = parse_job(data, "job.yaml", default_site())
    assert isinstance(job.trajectory, ContourConfig)
    assert job.trajectory.elbow is Elbow.Q2_NEGATIVE


def test_job_file_syntax_error(tmp_path: Path) -> None:
    path = write(tmp_path, "job.yaml", "name: x\nduration_s: 5\ntrajectory: {kind: step\n")
    with pytest.raises(ConfigError) as info:
        load_job(path, default_site())
    assert info.value.file == str(path)
    assert info.value.key.startswith("line ")


def test_site_spin_wait() -> None:
    assert load_site(REPO / "configs" / "site-vcan0.yaml").realtime.spin_wait_us == 100.0
    assert default_site().realtime.spin_wait_us == 0.0
    data = site_data()
    data["realtime"]["spin_wait_us"] = -5
    assert_located(parse_site_error(data), "site.yaml", "realtime.spin_wait_us", "-5", "0")
