"""Faults a user meets end in one clear line and lose nothing: a full disk (run.py's report, a checkpoint), a folder
that cannot be written (a script's run folder, run.py's --out), runs that fail inside a sweep, the state at an error
given to --resume, damaged checkpoint files, a float flag of inf or nan, Ctrl-C during the imports.

The full disk and the read-only folder are real: a tmpfs of a few hundred KB, mounted for the test (root only; the
test is skipped where the machine does not allow the mount)."""

import contextlib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

import common.checkpoint
from conftest import ROOT
from helpers import SMOKE, run_script

import run  # benchmarks/run.py
from test_sweeps import FLAGS, NAME, command, write_record


@contextlib.contextmanager
def tmpfs(path, size_kb: int):
    """A tmpfs of `size_kb` KB at `path` (made), unmounted afterwards; the test is skipped where mounting fails."""
    path.mkdir(parents=True, exist_ok=True)
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs", str(path)],
                             capture_output=True, text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({mounted.stderr.strip() or mounted.returncode})")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def read_only(path):
    subprocess.run(["mount", "-o", "remount,ro", str(path)], check=True, capture_output=True)


def fill(folder):
    """Write into `folder` until its disk is full."""
    with open(folder / "filler", "wb", buffering=0) as f, contextlib.suppress(OSError):
        while True:
            f.write(b"\0" * 4096)


def sweep(out, *options, extra=FLAGS, steps=300):
    return subprocess.run(command(out, *options, extra=extra, steps=steps), cwd=ROOT, capture_output=True, text=True,
                          timeout=600)


def test_a_full_disk_leaves_the_report_files_as_they_were(tmp_path):
    with tmpfs(tmp_path / "disk", 400) as out:
        write_record(out, NAME)
        (out / "results.csv").write_text("an earlier sweep's table\n")
        fill(out)
        result = sweep(out, "--report-only")
        assert result.returncode == 1 and "Traceback" not in result.stdout + result.stderr, result.stderr
        assert "run.py: error: the report could not be written into" in result.stdout and "disk" not in result.stderr
        assert "| Pendulum-v1 | per | 1/1 | -1000.0 |" in result.stdout  # still printed
        assert (out / "results.csv").read_text() == "an earlier sweep's table\n"
        assert not list(out.glob("*.tmp")) and not (out / "results.md").exists()


def test_write_atomically_removes_its_temporary_file_when_the_disk_is_full(tmp_path):
    with tmpfs(tmp_path / "disk", 200) as out:
        (out / "table.md").write_text("old\n")
        fill(out)
        with pytest.raises(OSError):
            run.write_atomically(out / "table.md", "x" * 100_000)
        assert (out / "table.md").read_text() == "old\n" and sorted(p.name for p in out.iterdir()) == ["filler", "table.md"]


def test_a_full_disk_during_a_checkpoint_ends_in_one_line_naming_the_last_good_one(tmp_path):
    """Two env steps an iteration, a checkpoint every 4 steps: the save at step 4 fits, the one at step 8 (a larger
    state) does not. The run names step 8 (the iteration it had done), the disk and the good checkpoint of step 4;
    nothing is left of the failed write and no state at the error is attempted on the full disk."""
    with tmpfs(tmp_path / "disk", 400) as disk:
        def save(iteration, path):
            blob = torch.zeros(20_000 if iteration < 4 else 200_000)  # 80 KB, then 800 KB
            common.checkpoint.save(dict(script="s.py", args={}, global_step=iteration * 2, blob=blob), path)

        path = str(disk / "s.pt")
        with pytest.raises(SystemExit) as stopped:
            with common.checkpoint.Lifecycle("s.py", save, path, True, 4, 0, 10, 2) as lifecycle:
                for iteration in range(1, 11):
                    lifecycle.save_if_due(iteration)
        assert stopped.value.code == (f"s.py: stopped at step 8: could not write the checkpoint {path}: the disk is "
                                      f"full; the last good checkpoint is {path} (step 4)")
        assert sorted(p.name for p in disk.iterdir()) == ["s.pt"]
        assert common.checkpoint.verified_step(path) == 4


def test_a_script_started_in_a_folder_that_cannot_be_written_stops_in_one_line(tmp_path):
    with tmpfs(tmp_path / "ro", 64) as folder:
        read_only(folder)
        result = run_script("maper_sac.py", folder, *SMOKE, "--total-timesteps", "300", check=False)
    assert result.returncode == 1 and "Traceback" not in result.stderr, result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith(f"maper_sac.py: error: cannot write the run's folder "
                                                             f"{folder}/runs/")
    assert "Read-only file system" in result.stderr


def test_run_py_refuses_an_out_it_cannot_write_and_prints_a_report_of_a_read_only_folder(tmp_path):
    with tmpfs(tmp_path / "ro", 64) as folder:
        write_record(folder, NAME)
        read_only(folder)
        refused = sweep(folder / "sweep")
        assert refused.returncode == 2 and "Traceback" not in refused.stderr, refused.stderr
        assert f"--out {folder}/sweep: cannot write there (Read-only file system)" in refused.stderr.splitlines()[-1]
        printed = sweep(folder, "--report-only")
        assert printed.returncode == 0 and "Traceback" not in printed.stderr, printed.stderr
        assert "cannot be written (Read-only file system): this report is printed, not written" in printed.stdout
        assert "| Pendulum-v1 | per | 1/1 | -1000.0 |" in printed.stdout and not (folder / "results.md").exists()
    proc = sweep(Path("/proc/maper-test"))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "--out /proc/maper-test: cannot write" in proc.stderr


def test_a_sweep_whose_runs_fail_says_why_and_exits_non_zero(tmp_path):
    result = sweep(tmp_path, extra=FLAGS + " --batch-size 0")
    reason = "maper_sac.py: error: --total-timesteps, --num-envs, --buffer-size and --batch-size must all be positive"
    assert result.returncode == 1, result.stdout + result.stderr
    assert f"{NAME}: failed, exit 1 after" in result.stdout and result.stdout.count(reason) == 1, result.stdout
    assert "run.py: 1 of 1 runs failed (Pendulum-v1__per__1)" in result.stderr
    assert json.loads((tmp_path / "records" / f"{NAME}.json").read_text())["failure"] == reason
    negative = subprocess.run(command(tmp_path / "neg", steps=-5), cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert negative.returncode == 2 and "--total-timesteps must be positive (got -5)" in negative.stderr
    assert not (tmp_path / "neg").exists()  # refused before anything ran


def checkpoint_pair(folder):
    """A good checkpoint of step 4 and the state at an error of step 6 beside it, as a script writes them."""
    state = dict(script="maper_sac.py", args=dict(seed=1), run_name="r", global_step=4, blob=torch.ones(3))
    common.checkpoint.save(state, folder / "maper_sac.pt")
    common.checkpoint.save(dict(state, global_step=6), common.checkpoint.error_path(folder / "maper_sac.pt"))
    return folder / "maper_sac.pt", folder / "maper_sac.error.pt"


def test_the_state_at_an_error_is_never_resumed_from(tmp_path):
    good, at_error = checkpoint_pair(tmp_path)
    with pytest.raises(common.checkpoint.CheckpointError) as refused:
        common.checkpoint.load(at_error, "maper_sac.py", dict(seed=1))
    assert str(refused.value) == (f"{at_error} is the state at an error (possibly NaN weights), kept for inspection "
                                  f"and never resumed from; the last good one is {good}")
    renamed = tmp_path / "renamed.pt"  # marked inside, not only by its name
    at_error.rename(renamed)
    with pytest.raises(common.checkpoint.CheckpointError, match="is the state at an error"):
        common.checkpoint.load(renamed, "maper_sac.py", dict(seed=1))
    assert common.checkpoint.load(good, "maper_sac.py", dict(seed=1))["global_step"] == 4  # the good one resumes


def test_a_script_refuses_to_resume_the_state_at_an_error_in_one_line(tmp_path):
    run_script("maper_sac.py", tmp_path, *SMOKE, "--total-timesteps", "300", "--eval-episodes", "0", "--run-name", "r",
               "--save-model")
    good = tmp_path / "runs" / "r" / "maper_sac.pt"
    at_error = good.with_name("maper_sac.error.pt")
    at_error.write_bytes(good.read_bytes())  # a good state under the error's name: refused by the name too
    result = run_script("maper_sac.py", tmp_path, *SMOKE, "--total-timesteps", "300", "--eval-episodes", "0",
                        "--resume", str(at_error), check=False)
    assert result.returncode == 1 and result.stderr.strip().splitlines() == [
        f"maper_sac.py: error: {at_error} is the state at an error (possibly NaN weights), kept for inspection and "
        f"never resumed from; the last good one is {good}"], result.stderr


@pytest.mark.parametrize("damage", ["empty", "truncated", "header"])
def test_a_damaged_checkpoint_is_named_damaged_and_the_good_state_before_it_is_named(tmp_path, damage):
    path = tmp_path / "maper_sac.pt"
    state = dict(script="maper_sac.py", args=dict(seed=1), run_name="r", global_step=4, blob=torch.ones(1000))
    common.checkpoint.save(state, path)
    common.checkpoint.save(dict(state, global_step=8), path)  # the step-4 one moves to maper_sac.prev.pt
    data = path.read_bytes()
    path.write_bytes({"empty": b"", "truncated": data[: len(data) // 2],
                      "header": b"\x50\x4b\x03\x04" + bytes(60) + data[64:]}[damage])
    with pytest.raises(common.checkpoint.CheckpointError) as refused:
        common.checkpoint.load(path, "maper_sac.py", dict(seed=1))
    message = str(refused.value)
    assert message == (f"cannot read checkpoint {path}: the file is damaged (empty, truncated or overwritten) or not a "
                       f"checkpoint of these scripts; the good state before it is in {tmp_path / 'maper_sac.prev.pt'}")
    assert "weights_only" not in message


@pytest.mark.parametrize("script", ["maper_sac.py", "maper_td3.py", "maper_mbpo.py", "maper_rainbow.py"])
def test_a_float_flag_of_inf_or_nan_is_refused_at_start_up(tmp_path, script):
    for value in ("inf", "nan"):
        result = run_script(script, tmp_path, "--env-id", "Pendulum-v1", "--learning-rate", value, check=False)
        assert result.returncode == 1 and result.stderr.strip().splitlines()[-1] == (
            f"{script}: error: --learning-rate must be a finite number"), result.stderr
    assert not (tmp_path / "runs").exists()


def test_ctrl_c_during_the_imports_ends_in_one_line(tmp_path):
    process = subprocess.Popen([sys.executable, str(ROOT / "maper_sac.py"), *SMOKE], cwd=tmp_path,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline:  # torch's library mapped: the process is importing, past its first lines
        with contextlib.suppress(OSError):
            if "libtorch" in open(f"/proc/{process.pid}/maps").read():
                break
        time.sleep(0.005)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    assert process.returncode == 1 and err.strip().splitlines() == [
        "maper_sac.py: interrupted by Ctrl-C outside the training loop"], err


def test_a_run_starts_with_one_line_naming_what_runs_and_a_resumed_run_says_where_it_resumes(tmp_path):
    """With stderr redirected (no progress bar), a run's first line says what runs and where it writes; a resumed
    run's second line, from where it goes on."""
    first = run_script("maper_sac.py", tmp_path, *SMOKE, "--total-timesteps", "300", "--eval-episodes", "0",
                       "--run-name", "r", "--save-model")
    assert first.stderr.splitlines()[0] == ("maper_sac.py: Pendulum-v1, --replay maper --model-heads both, seed 1, "
                                            "300 steps; logs in runs/r")
    path = tmp_path / "runs" / "r" / "maper_sac.pt"
    result = run_script("maper_sac.py", tmp_path, *SMOKE, "--total-timesteps", "400", "--eval-episodes", "0",
                        "--resume", str(path))
    assert result.stderr.splitlines()[:2] == ["maper_sac.py: Pendulum-v1, --replay maper --model-heads both, seed 1, "
                                              "400 steps; logs in runs/r",
                                              f"maper_sac.py: resuming run r from {path} at step 300"]


def test_a_reissued_sweep_says_it_resumes(tmp_path):
    """A run of the sweep's that a killed driver left at step 250 (its first gradient steps done): the sweep issued
    again goes on from its checkpoint and says so."""
    extra = FLAGS + " --checkpoint-frequency 250"
    (tmp_path / "runs" / NAME).mkdir(parents=True)
    run_script("maper_sac.py", tmp_path, "--env-id", "Pendulum-v1", "--seed", "1", "--total-timesteps", "250",
               "--run-name", NAME, *run.MODES["per"].split(), *extra.split())
    result = sweep(tmp_path, extra=extra)
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"{NAME}: resuming from {tmp_path}/runs/{NAME}/maper_sac.pt (step 250)" in result.stdout, result.stdout

