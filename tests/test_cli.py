"""The `idbf-lr` command itself: light to start, honest help, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from idbf_lr import __version__
from idbf_lr.cli import build_parser, main, parse_args
from idbf_lr.cli.options import DeprecatedFlag


def test_the_cli_starts_without_torch_or_lerobot():
    code = "import sys, idbf_lr.cli; print(sorted(m for m in ('torch', 'lerobot') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"  # so `idbf-lr --help` takes a fraction of a second, not seconds


def test_python_dash_m_runs_the_same_command():
    out = subprocess.run(
        [sys.executable, "-m", "idbf_lr.cli", "--version"], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == f"idbf-lr {__version__}"  # what `idbf-lr bench cli` and the train tests call


def test_version_and_defaults_in_help(capsys):
    with pytest.raises(SystemExit):
        main(["--version"])
    assert capsys.readouterr().out.strip() == f"idbf-lr {__version__}"
    demo = build_parser()._subparsers._group_actions[0].choices["demo"].format_help()
    assert "episodes per method (default: 4)" in demo and "(default: 0)" in demo
    push = build_parser()._subparsers._group_actions[0].choices["push"].format_help()
    assert "hub dataset repo" in push and "(default: None)" not in push


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["demo", "--episodes", "0"], "must be a positive integer, got 0"),
        (
            ["eval-model", "--policy.path", "policies/nav/idbf", "--root", "/no/such/dataset"],
            "no LeRobot dataset",
        ),
        (["info", "--root", "/no/such/dataset"], "is not a LeRobotDataset"),
        (
            ["eval-barrier", "--policy.path", "policies/nav/idbf", "--root", "/no/such/dataset"],
            "no LeRobot dataset",
        ),
        (
            ["train", "--env", "nav", "--policy.type", "idbf", "--root", "/no/such/dataset"],
            "is not a LeRobotDataset",
        ),
        (["bench", "train", "--envs", "nav"], "bench train needs --root"),
        (["viz", "--episodes", "0"], "must be a positive integer"),
    ],
)
def test_bad_input_is_one_line(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines() if "pybullet build time" not in line]
    assert message in err[-1] and err[-1].startswith("idbf-lr")


def test_every_flag_of_every_command_has_help_text():
    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices
    missing = [
        f"{name} {action.dest}"
        for name, command in commands.items()
        for action in command._actions
        if action.dest != "help" and not action.help
    ]
    assert not missing, missing
    assert {"wrap", "push-policy", "train", "eval", "eval-model"} <= set(commands)


# --- one vocabulary: new spellings, deprecated aliases, flags a mode ignores, exit statuses ---------------


@pytest.mark.parametrize(
    ("argv", "dest", "value", "old"),
    [
        (["train", "--policy", "idbf", "--root", "d"], "policy_type", "idbf", "--policy"),
        (["check", "--policy", "c", "--root", "d"], "policy_path", "c", "--policy"),
        (["eval-model", "--policy", "c", "--root", "d"], "policy_path", "c", "--policy"),
        (["eval-barrier", "--policy", "c", "--root", "d"], "policy_path", "c", "--policy"),
        (["wrap", "--base", "b", "--idbf", "i", "--output-dir", "o"], "policy_path", "b", "--base"),
        (["push-policy", "--path", "p", "--repo-id", "me/p"], "policy_path", "p", "--path"),
        (["viz", "--policy", "c"], "idbf", "c", "--policy"),
        (["bench", "filter", "--policy", "c"], "idbf", "c", "--policy"),
        (
            ["train", "--policy.type", "idbf", "--root", "d", "--hold-out"],
            "holdout_fraction",
            0.1,
            "--hold-out",
        ),
        (
            ["train", "--policy.type", "idbf", "--root", "d", "--check-root", "t"],
            "test_root",
            "t",
            "--check-root",
        ),
    ],
)
def test_an_old_spelling_warns_in_one_line_and_does_what_the_new_one_does(argv, dest, value, old):
    with pytest.warns(DeprecatedFlag, match=f"^{old} is deprecated: use --"):
        args = parse_args(argv)
    assert getattr(args, dest) == value


def test_the_deprecation_warning_a_user_sees_is_one_line():
    argv = [sys.executable, "-m", "idbf_lr.cli", "eval-model", "--policy", "c", "--root", "/no/x"]
    done = subprocess.run(
        argv, capture_output=True, text=True
    )  # stops at the missing dataset, after the warning
    assert done.returncode == 2
    lines = [line for line in done.stderr.splitlines() if "pybullet build time" not in line]
    assert lines == [
        "idbf-lr: warning: --policy is deprecated: use --policy.path",
        "idbf-lr: error: no LeRobot dataset at /no/x (meta/info.json missing)",
    ]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["eval", "--env", "nav", "--suite", "robust", "--rerun", "save"], "--rerun has no effect with eval --suite"),
        (["eval", "--env", "nav", "--suite", "robust", "--memory-frames", "40", "--methods", "idbf"], "--methods, --memory-frames have"),
        (["eval", "--env", "nav", "--methods", "pi_ref", "idbf", "--bc-thresholds", "0.3"], "--bc-thresholds has no effect"),
        (["eval-model", "--policy.path", "c", "--root", "d", "--drives", "3"], "--drives has no effect with eval-model without --prediction-check"),
        (["check", "--policy.path", "c", "--root", "d", "--output-dir", "o"], "--output-dir has no effect with check without --calibrate"),
        (["check", "--policy.path", "c", "--root", "d", "--calibrate"], "--calibrate (it writes a calibrated copy) needs --output-dir"),
        (["check", "--policy.path", "c", "--root", "d", "--fallback", "data"], "--fallback has no effect with check without --closed-loop"),
        (["train", "--env", "nav", "--policy.type", "idbf", "--root", "d", "--image-key", "k"], "--image-key has no effect with --env"),
        (["train", "--policy.type", "bc_density", "--root", "d", "--bc-density", "b"], "--bc-density has no effect"),
        (["train", "--policy.type", "idbf", "--root", "d", "--no-check", "--test-root", "t"], "--test-root has no effect with --no-check"),
        (["train", "--root", "d"], "the following argument is required: --policy.type"),
        (["wrap", "--idbf", "i", "--output-dir", "o"], "the following argument is required: --policy.path"),
        (["bench", "train", "--idbf", "i"], "--idbf has no effect with bench cli / collect / train"),
        (["bench", "filter", "--root", "d"], "--root has no effect with bench cli / collect / filter"),
        (["bench", "filter", "--workers", "4"], "--workers has no effect with bench cli / filter / train"),
        (["check", "--policy.path", "c", "--root", "d", "--closed-loop-starts", "8"], "--closed-loop-starts has no effect"),
    ],
)  # fmt: skip
def test_a_flag_the_mode_ignores_or_a_missing_one_is_a_one_line_usage_error(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_info.value.code == 2 and len(err) == 1 and err[0].startswith("idbf-lr: error: ")
    assert message in err[0]


def test_a_bad_env_is_refused_before_torch_or_lerobot_is_imported():
    code = (
        "import sys\nfrom idbf_lr.cli import main\ntry:\n    main(['eval', '--env', 'moon'])\n"
        "except SystemExit as e:\n    print(e.code, sorted(m for m in ('torch', 'lerobot') if m in sys.modules))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "2 []"
    assert done.stderr.strip().startswith(
        "idbf-lr: error: argument --env: unknown env 'moon': one of driving"
    )


def test_a_crash_exits_3_with_its_traceback_a_failed_check_1(monkeypatch, capsys):
    import idbf_lr.cli.viz as viz

    def broken(args):
        raise KeyError("a bug")

    monkeypatch.setattr(viz, "_cmd_demo", broken)
    with pytest.raises(SystemExit) as crashed:
        main(["demo"])  # the parser, built by main, binds the broken handler
    err = capsys.readouterr().err
    assert crashed.value.code == 3 and "Traceback" in err and "KeyError: 'a bug'" in err
    assert err.strip().splitlines()[-1].startswith("idbf-lr: crashed (KeyError)")


def test_a_runtime_error_from_torch_is_a_crash_and_one_of_ours_a_one_line_error(monkeypatch, capsys):
    """A shape error deep in torch is a bug (exit 3, traceback); a RuntimeError this package raises with a
    message is a one-line error (exit 2)."""
    import torch

    import idbf_lr.cli.viz as viz

    def shapes(args):
        torch.cat([torch.zeros(2, 3), torch.zeros(3)])

    monkeypatch.setattr(viz, "_cmd_demo", shapes)
    with pytest.raises(SystemExit) as crashed:
        main(["demo"])
    err = capsys.readouterr().err
    assert crashed.value.code == 3 and "Traceback" in err
    assert err.strip().splitlines()[-1].startswith("idbf-lr: crashed (RuntimeError)")

    def ours(args):
        from idbf_lr.policies.idbf.sampler import LatentSupportBank

        LatentSupportBank(4).distance(torch.zeros(1, 2))

    monkeypatch.setattr(viz, "_cmd_demo", ours)
    with pytest.raises(SystemExit) as refused:
        main(["demo"])
    err = capsys.readouterr().err
    assert refused.value.code == 2 and "Traceback" not in err
    assert err.strip() == "idbf-lr: error: LatentSupportBank.distance before any latent was added"


class StubReport:
    """What ``trust_report`` returns, for the CLI's side of ``check``: passed or not, with a margin."""

    def __init__(self, passed: bool, margin: dict | None = None, margin_error: str | None = None):
        self.passed = passed
        self.demonstration_bank = None  # the real report's with calibrate (tests/eval/test_trust.py)
        self.figures = {} if margin is None else {"margin": margin}
        if margin_error:
            self.figures["margin_error"] = margin_error

    def text(self) -> str:
        return f"trust report {'PASSED' if self.passed else 'FAILED'}: stub"

    def save(self, folder):
        from pathlib import Path

        path = Path(folder) / "trust_report.json"
        path.write_text(json.dumps({"passed": self.passed}))
        return path

    def to_dict(self) -> dict:
        return {"passed": self.passed}


MARGIN = {
    "b0": 0.12345,
    "barrier_floor": -0.01,
    "exit_quantile_b": 0.12,
    "doomed_quantile_b": None,
    "doomed_share": 0.0,
    "data_median_b": 0.2,
    "capped": False,
    "exits": 900,
}


@pytest.fixture
def checkpoint_copy(tmp_path):
    import shutil

    from tests.test_golden_outputs import REPO

    folder = tmp_path / "idbf"
    shutil.copytree(REPO / "policies" / "nav" / "idbf", folder)
    return folder


def stub_trust_report(monkeypatch, report: StubReport, seen: dict):
    import idbf_lr.eval.trust as trust

    def fake(checkpoint, root, repo_id, **kwargs):
        seen.update(repo_id=repo_id, **kwargs)
        return report

    monkeypatch.setattr(trust, "trust_report", fake)


def test_check_calibrate_writes_a_calibrated_copy_and_leaves_the_checkpoint_alone(
    checkpoint_copy, tmp_path, monkeypatch, capsys
):
    seen: dict = {}
    stub_trust_report(monkeypatch, StubReport(True, MARGIN), seen)
    before = {p.name: p.read_bytes() for p in checkpoint_copy.iterdir()}
    out = tmp_path / "calibrated"
    main(["check", "--policy.path", str(checkpoint_copy), "--root", str(tmp_path / "my_test"), "--calibrate",
          "--output-dir", str(out), "--save"])  # fmt: skip
    assert {p.name: p.read_bytes() for p in checkpoint_copy.iterdir()} == before  # not edited in place
    config = json.loads((out / "config.json").read_text())
    assert config["filter_margin"] == 0.1235 and config["filter_barrier_floor"] == -0.01
    assert (out / "model.safetensors").read_bytes() == before["model.safetensors"]
    assert json.loads((out / "trust_report.json").read_text()) == {"passed": True}  # the copy's report
    assert (
        seen["calibrate"] is True and seen["repo_id"] == "local/my_test"
    )  # the root's name: nothing recorded
    assert f"calibrated copy written to {out}" in capsys.readouterr().out
    with pytest.raises(SystemExit) as refused:  # never into a folder that holds something
        main(
            [
                "check",
                "--policy.path",
                str(checkpoint_copy),
                "--root",
                "d",
                "--calibrate",
                "--output-dir",
                str(out),
            ]
        )
    assert refused.value.code == 2 and "is not empty" in capsys.readouterr().err


def test_check_calibrate_writes_nothing_when_the_report_fails_or_no_margin_could_be_set(
    checkpoint_copy, tmp_path, monkeypatch, capsys
):
    for report, status in [
        (StubReport(False, MARGIN), 1),
        (StubReport(True, None, margin_error="only 12 trajectories left the data"), 1),
    ]:
        stub_trust_report(monkeypatch, report, {})
        out = tmp_path / f"out_{status}_{report.passed}"
        with pytest.raises(SystemExit) as exit_info:
            main(["check", "--policy.path", str(checkpoint_copy), "--root", "d", "--calibrate",
                  "--output-dir", str(out), "--save"])  # fmt: skip
        captured = capsys.readouterr()
        assert exit_info.value.code == status and not out.exists()
        assert "report not saved" in captured.out
        assert not (checkpoint_copy / "trust_report.json").read_text().startswith('{"passed": false')
    assert "no margin calibrated: only 12 trajectories" in captured.err


def test_check_closed_loop_asks_the_report_for_the_imagined_loop_and_only_then(checkpoint_copy, monkeypatch):
    seen: dict = {}
    stub_trust_report(monkeypatch, StubReport(True, None), seen)
    main(["check", "--policy.path", str(checkpoint_copy), "--root", "d", "--closed-loop",
          "--closed-loop-starts", "12"])  # fmt: skip
    assert seen["closed_loop"] is True and seen["loop_config"].starts == 12
    main(["check", "--policy.path", str(checkpoint_copy), "--root", "d"])
    assert seen["closed_loop"] is False and seen["loop_config"] is None
    with pytest.raises(SystemExit) as ignored:
        main(["check", "--policy.path", str(checkpoint_copy), "--root", "d", "--closed-loop-starts", "12"])
    assert ignored.value.code == 2
    with pytest.raises(SystemExit) as none:
        main(
            [
                "check",
                "--policy.path",
                str(checkpoint_copy),
                "--root",
                "d",
                "--closed-loop",
                "--closed-loop-starts",
                "0",
            ]
        )
    assert none.value.code == 2


def test_the_report_text_says_what_the_closed_loop_found():
    from idbf_lr.eval.trust import TrustReport

    part = {
        "exit_rate_filtered": 0.054,
        "exit_rate_unfiltered": 1.0,
        "replay_exit_rate": 0.219,
        "worst_reference": "corner_1",
        "worst_exit_rate_filtered": 0.109,
    }
    loop = {"starts": 64, "horizon_steps": 80, "judged_by": "decoded", "decoded": part, "verdict": "pass"}

    def report_text(imagined_loop: dict) -> str:
        """The printed report of an idbf whose only figures are this closed loop."""
        return TrustReport(
            "idbf", "ckpt", "local/x at x", [], {"barrier": {"imagined_loop": imagined_loop}}
        ).text()

    text = report_text(loop)
    assert (
        "64 held-out starts x every reference x 80 steps, judged in the decoded imagination: filtered 5.4 % "
        "leave the data (unfiltered 100.0 %), the replays of the data's own actions 21.9 %; worst reference "
        "corner_1 10.9 %; verdict pass"
    ) in text
    horizons = [(20, 0.036, 0.125), (40, 0.163, 0.188), (60, 0.846, 0.359), (80, 0.917, 0.391)]
    rows = [{"steps": h, "exit_rate_filtered": f, "replay_exit_rate": r} for h, f, r in horizons]
    staged = {**loop, "decoded": {**part, "by_horizon": rows}}
    text = report_text(staged)
    assert (
        "corner_1 10.9 %; within 1, 2, ... look-aheads, filtered / replays leaving (%): 4 / 12, 16 / 19, 85 / 36, "
        "92 / 39; verdict pass"
    ) in text
    short = {
        **loop,
        "judged_by": "latent",
        "latent": {**part, "replay_exit_rate": 0.391},
        "judged_steps": 40,
        "exit_rate_filtered": 0.163,
        "exit_rate_unfiltered": 0.797,
        "replay_exit_rate": 0.188,
    }
    text = report_text(short)
    assert (
        "judged in the latent imagination over its first 40 steps (beyond them its replays of the data's own "
        "actions drift off the data: 39.1 % by step 80): filtered 16.3 % leave the data (unfiltered 79.7 %), "
        "the replays of the data's own actions 18.8 %"
    ) in text
    blind = {**loop, "judged_by": None, "verdict": "inconclusive"}
    assert "inconclusive" in report_text(blind)


def test_collect_records_its_repo_id_and_its_default_root_is_data_slash_the_repo_name(tmp_path, monkeypatch):
    from idbf_lr.data.collect import dataset_repo_id

    monkeypatch.chdir(tmp_path)
    main(["collect", "--env", "nav", "--episodes", "1", "--episode-length", "5", "--repo-id", "me/recorded"])
    assert (
        dataset_repo_id(tmp_path / "data" / "recorded") == "me/recorded"
    )  # what check, train, ... default to
