"""benchmarks/run.py across interruptions: a re-issued sweep never mixes runs made with other flags, a run
that fails keeps its last good checkpoint and is retried from it, a cluster job that times out is retried
from its checkpoint, a stopped driver stops its runs (and no second driver shares its folder), and
provenance comes from the process that ran the run."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from conftest import ROOT
from helpers import run_script

import run  # benchmarks/run.py (benchmarks/ is on the path: pytest.ini)

# SAC on Pendulum, small: learning from step 200, 5 gradient steps every 50 env steps
FLAGS = ("--learning-starts 200 --batch-size 16 --hidden-sizes 16 16 --train-frequency 50 --gradient-steps 5 "
         "--loss-window 5 --eval-frequency 300 --eval-episodes 1 --no-cuda")
NAME = "Pendulum-v1__per__1"


def command(out, *options, steps=300, extra=FLAGS, modes=("per",)):
    return [sys.executable, str(ROOT / "benchmarks" / "run.py"), "--script", "maper_sac.py", "--env-ids", "Pendulum-v1",
            "--modes", *modes, "--seeds", "1", "--total-timesteps", str(steps), "--workers", "1", "--out", str(out),
            f"--extra={extra}", *options]


def sweep(out, *options, check=True, **kwargs) -> subprocess.CompletedProcess:
    result = subprocess.run(command(out, *options, **kwargs), cwd=ROOT, capture_output=True, text=True, timeout=600)
    if check:
        assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    return result


def record(out, name=NAME) -> dict:
    return json.loads((out / "records" / f"{name}.json").read_text())


def test_commands_are_compared_by_script_and_flags_and_not_by_where_they_ran():
    old = "/venv/bin/python /a/maper_sac.py --env-id Hopper --seed 1 --total-timesteps 1000 --hidden-sizes 64 64 " \
          "--save-buffer --checkpoint-frequency 100 --resume runs/x/maper_sac.pt"
    same = ["/other/python", "/b/maper_sac.py", "--seed", "1", "--env-id", "Hopper", "--total-timesteps=1000",
            "--hidden-sizes", "64", "64", "--checkpoint-frequency", "5000"]
    assert run.differences(old, same) == []  # another Python, folder, order, checkpointing: the same run
    other = ["/b/maper_td3.py", "--env-id", "Hopper", "--seed", "1", "--total-timesteps", "2000", "--hidden-sizes", "64",
             "--eval-frequency", "500"]
    assert run.differences(old, other) == [
        "--eval-frequency absent (now --eval-frequency 500)", "--hidden-sizes 64 64 (now --hidden-sizes 64)",
        "--total-timesteps 1000 (now --total-timesteps 2000)", "maper_sac.py (now maper_td3.py)"]


def test_a_sweep_issued_again_with_other_flags_is_refused_or_run_again(tmp_path):
    sweep(tmp_path)
    first = record(tmp_path)
    for options, kwargs, named in (([], dict(steps=350), "--total-timesteps 300 (now --total-timesteps 350)"),
                                   ([], dict(extra=FLAGS + " --batch-size 8"), "--batch-size 16 (now --batch-size 8)")):
        refused = sweep(tmp_path, *options, check=False, **kwargs)
        assert refused.returncode != 0 and "1 of these runs" in refused.stderr and named in refused.stderr, refused.stderr
        assert record(tmp_path) == first  # nothing was touched
    # run-control flags that cannot change a result are not a difference: the run is skipped as done
    assert "1 already done, 0 to run" in sweep(tmp_path, extra=FLAGS + " --checkpoint-frequency 100").stdout
    rerun = sweep(tmp_path, "--rerun-changed", steps=350)
    assert "1 to run" in rerun.stdout
    again = record(tmp_path)
    assert "--total-timesteps 350" in again["command"] and again["curve"][-1][0] == 350


def test_a_run_that_fails_keeps_its_last_good_checkpoint_and_is_retried_from_it(tmp_path, monkeypatch):
    # the run diverges at its first attempt only: a priority turns NaN at step 400 (after the checkpoint at 300)
    extra = FLAGS + " --checkpoint-frequency 150 --save-buffer"
    marker = tmp_path / "diverged"
    monkeypatch.setenv("PYTHONPATH", f"{ROOT / 'tests' / 'diverge'}{os.pathsep}{ROOT}")  # sitecustomize: the NaN, once
    monkeypatch.setenv("DIVERGE_AT_STEP", "400")
    monkeypatch.setenv("DIVERGE_MARKER", str(marker))
    result = sweep(tmp_path, "--retries", "1", steps=600, extra=extra)
    assert marker.exists()  # the first attempt did diverge
    done = record(tmp_path)
    assert done["returncode"] == 0 and done["attempts"] == 2 and done["status"] == "finished", result.stdout
    assert done["resumed_from"] == 300  # the periodic checkpoint before the error, not the state at the error
    log = (tmp_path / "logs" / f"{NAME}.log").read_text()
    assert "the state at the error in runs/Pendulum-v1__per__1/maper_sac.error.pt, the last good checkpoint in " \
           "runs/Pendulum-v1__per__1/maper_sac.pt" in log
    assert "run.py: attempt 2, " in log and f"--resume {tmp_path}/runs/{NAME}/maper_sac.pt" in log
    at_error = torch.load(tmp_path / "runs" / NAME / "maper_sac.error.pt", weights_only=True)
    assert at_error["global_step"] == 399


def test_an_unreadable_checkpoint_is_set_aside_and_the_run_starts_afresh(tmp_path):
    (tmp_path / "runs" / NAME).mkdir(parents=True)
    (tmp_path / "runs" / NAME / "maper_sac.pt").write_bytes(b"half a checkpoint")
    result = sweep(tmp_path, extra=FLAGS + " --checkpoint-frequency 100")
    assert "cannot read checkpoint" in result.stdout and "starting afresh" in result.stdout, result.stdout
    assert record(tmp_path)["returncode"] == 0 and record(tmp_path)["resumed_from"] is None
    aside = list((tmp_path / "set-aside").iterdir())  # kept for a look, not deleted
    assert len(aside) == 1 and (aside[0] / "maper_sac.corrupt.pt").read_bytes() == b"half a checkpoint"


def wait_for(condition, seconds=120):
    deadline = time.time() + seconds
    while time.time() < deadline and not condition():
        time.sleep(0.1)
    assert condition()


def sweep_processes(out) -> list:
    """The pids of every process whose command line names `out`: the driver and its runs."""
    found = []
    for pid in os.listdir("/proc"):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                if str(out).encode() in f.read() and int(pid) != os.getpid():
                    found.append(int(pid))
        except (OSError, ValueError):
            continue
    return found


STOPPED_STEPS = 2500  # far more than the run gets to before the driver is stopped, just after its first checkpoint (100)


@pytest.mark.parametrize("stop", ["SIGTERM to the driver", "Ctrl-C to the process group"])
def test_a_stopped_sweep_stops_its_runs_and_the_reissued_sweep_finishes_them(tmp_path, stop):
    extra = FLAGS + " --checkpoint-frequency 100 --save-buffer"
    driver = subprocess.Popen(command(tmp_path, "--retries", "2", steps=STOPPED_STEPS, extra=extra), cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    # a second driver on the same folder is refused while the first is alive (the lock file names its holder once
    # it is locked); this while the first one's run starts, so that the run is stopped soon after its checkpoint
    lock = tmp_path / ".run.lock"
    wait_for(lambda: lock.exists() and lock.read_text().startswith("run.py"))
    second = sweep(tmp_path, check=False, steps=STOPPED_STEPS, extra=extra)
    assert second.returncode == 1 and "another run.py is running a sweep into" in second.stderr, second.stderr
    checkpoint = tmp_path / "runs" / NAME / "maper_sac.pt"
    wait_for(checkpoint.exists)
    if stop == "SIGTERM to the driver":
        driver.send_signal(signal.SIGTERM)
    else:  # what a terminal sends: SIGINT to the driver and its run at once
        os.killpg(driver.pid, signal.SIGINT)
    output, _ = driver.communicate(timeout=120)
    assert driver.returncode == (143 if stop.startswith("SIGTERM") else 130), output
    assert sweep_processes(tmp_path) == []  # no run left behind
    stopped = record(tmp_path)
    assert stopped["status"] == "interrupted" and stopped["attempts"] == 1, output  # an interruption is not retried
    assert stopped["returncode"] == (143 if stop.startswith("SIGTERM") else 130)
    step = torch.load(checkpoint, weights_only=True)["global_step"]
    assert 0 < step < STOPPED_STEPS
    assert (tmp_path / "results.md").exists()
    # issued again, the same command resumes the interrupted run from its checkpoint and finishes it
    again = sweep(tmp_path, steps=STOPPED_STEPS, extra=extra)
    assert "1 runs, 0 already done, 1 to run" in again.stdout
    finished = record(tmp_path)
    assert finished["returncode"] == 0 and finished["resumed_from"] == step and finished["status"] == "finished"
    # its time is the whole run's: the stopped call's and this one's (each call's attempts listed)
    assert finished["run_wall_s"] == pytest.approx(stopped["wall_s"] + finished["wall_s"])
    assert len(finished["attempt_wall_s"]) == finished["attempts"] == 1 and stopped["run_wall_s"] == stopped["wall_s"]


def test_a_cluster_job_that_times_out_is_retried_from_its_checkpoint(tmp_path, monkeypatch):
    """submitit's local executor, the Slurm backend without Slurm: each job has 2 minutes; 50 s before that the
    job's run is told to checkpoint and stop; the sweep retries it from there, and writes its report. The first
    attempt is slowed (sitecustomize: 500 ms a priority update, 190 s for the run's 380) so that it cannot finish in
    its 70 s; each retry then has 70 s at full speed (10 s, the old budget, did not cover the run on a slow machine)."""
    monkeypatch.setenv("PYTHONPATH", f"{ROOT / 'tests' / 'diverge'}{os.pathsep}{ROOT}")
    monkeypatch.setenv("SLOW_MARKER", str(tmp_path / "slowed"))
    extra = FLAGS + " --checkpoint-frequency 100 --save-buffer --eval-episodes 0"
    result = sweep(tmp_path, "--backend", "slurm", "--slurm-cluster", "local", "--cpus-per-run", "1", "--slurm-time",
                   "2", "--signal-delay", "50", "--retries", "20", steps=4000, extra=extra, check=False)
    done = record(tmp_path)
    assert done["returncode"] == 0 and done["status"] == "finished", (result.stdout[-2000:], result.stderr[-2000:])
    assert (tmp_path / "slowed").exists()  # the slow first attempt has ended
    assert done["attempts"] >= 2 and done["resumed_from"] > 0  # it timed out at least once, and went on
    assert "attempt 2" in (tmp_path / "logs" / f"{NAME}.log").read_text()
    assert "stopped by SIGTERM" in (tmp_path / "logs" / f"{NAME}.log").read_text()
    assert (tmp_path / "results.md").exists() and result.returncode == 0


def test_provenance_is_what_the_process_that_ran_the_run_measured(tmp_path, monkeypatch):
    """The record's host, CPUs, device and packages are those run_subprocess returns (measured where it runs: a
    cluster node), not the driver's."""
    real = run.run_subprocess

    def on_a_node(*args, **kwargs):
        result = real(*args, **kwargs)
        return dict(result, where=dict(result["where"], host="node-7", cpus=96, device="NVIDIA H100"))

    monkeypatch.setattr(run, "run_subprocess", on_a_node)
    monkeypatch.setattr(sys, "argv", command(tmp_path)[1:])
    monkeypatch.chdir(ROOT)
    run.main()
    provenance = json.loads((tmp_path / "runs" / NAME / "run.json").read_text())
    for kept in (record(tmp_path), provenance):
        assert (kept["host"], kept["cpus"], kept["device"]) == ("node-7", 96, "NVIDIA H100")
        assert kept["packages"]["torch"] and kept["python"]  # the rest as measured


def test_a_run_that_starts_after_the_driver_was_stopped_is_stopped_at_once(tmp_path):
    """The driver's handler sets `stopping`, then signals the runs it knows; a run launched in between (its
    thread was past the check) sees `stopping` and gets its SIGTERM at once instead of running to its end."""
    import threading

    stopping, running = threading.Event(), {}
    stopping.set()
    start = time.time()
    result = run.run_subprocess([sys.executable, "-c", "import time; time.sleep(60)"], str(tmp_path),
                                str(tmp_path / "log"), 1, running, stopping)
    assert result["returncode"] == -signal.SIGTERM and time.time() - start < 30 and running == {}
    assert result["where"]["host"] and result["where"]["packages"]["torch"]


# -- a report never counts a run that has not finished; checkpoints cannot be silently corrupt ------------------


def write_record(out, name, **fields):
    """A record as run.py writes it, with `fields` over a finished run's."""
    env_id, mode, seed = name.split("__")  # the command run.py makes for this run, so that it is not "another command"
    base = dict(env_id=env_id, mode=mode, seed=int(seed), status="finished", returncode=0, wall_s=1.0, sps=1.0, gps=1.0,
                curve=[[300, -1000.0]], train_returns=[], learning={}, attempts=1, resumed_from=None,
                command=" ".join([sys.executable, str(ROOT / "maper_sac.py"), "--env-id", env_id, "--seed", seed,
                                  "--total-timesteps", "300", "--run-name", name, *run.MODES[mode].split(),
                                  *FLAGS.split()]))
    (out / "records").mkdir(parents=True, exist_ok=True)
    (out / "records" / f"{name}.json").write_text(json.dumps(dict(base, **fields)))


def test_a_report_counts_only_the_runs_whose_record_says_they_finished(tmp_path):
    """A run killed with its driver (a folder with its logs, no record) and a run recorded as interrupted are not
    finished: neither gives the table a final return, results.csv says what they are, and a line names them."""
    name = "Pendulum-v1__per__1"  # killed: what its run wrote, and no record
    run_script("maper_sac.py", tmp_path, "--env-id", "Pendulum-v1", *FLAGS.split(), "--replay", "per", "--model-heads",
               "none", "--seed", "1", "--total-timesteps", "300", "--run-name", name)
    assert (tmp_path / "runs" / name).is_dir()
    write_record(tmp_path, "Pendulum-v1__uniform__1", status="interrupted", returncode=143, curve=[[300, -1566.8]])
    result = sweep(tmp_path, "--report-only", modes=("per", "uniform"))
    table = (tmp_path / "results.md").read_text()
    assert "| Pendulum-v1 | per | 0/1 | n/a |" in table and "| Pendulum-v1 | uniform | 0/1 | n/a |" in table, table
    assert "Pendulum-v1__per__1 (no record" in table and "Pendulum-v1__uniform__1 (interrupted)" in table
    rows = (tmp_path / "results.csv").read_text().splitlines()
    assert rows[0].startswith("env_id,mode,seed,status,final_eval,") and len(rows) == 2, rows
    assert rows[1].startswith("Pendulum-v1,uniform,1,interrupted,,") and "-1566.8" not in result.stdout


def test_a_report_is_not_written_while_a_driver_writes_the_folder(tmp_path):
    write_record(tmp_path, NAME)
    (tmp_path / "results.md").write_text("the driver's\n")
    held = run.hold_lock(tmp_path / ".run.lock", "run.py")  # as a running driver holds it
    try:
        result = sweep(tmp_path, "--report-only")
    finally:
        held.close()
    assert "this report is printed, not written" in result.stdout and "| Pendulum-v1 | per | 1/1 | -1000.0 |" in result.stdout
    assert (tmp_path / "results.md").read_text() == "the driver's\n" and not (tmp_path / "results.csv").exists()


def test_a_report_of_other_flags_is_refused_not_presented_as_this_commands(tmp_path):
    write_record(tmp_path, NAME)  # made with --batch-size 16
    result = sweep(tmp_path, "--report-only", "--rerun-changed", extra=FLAGS + " --batch-size 64", check=False)
    assert result.returncode == 2 and "give one or the other" in result.stderr, result.stderr
    refused = sweep(tmp_path, "--report-only", extra=FLAGS + " --batch-size 64", check=False)
    assert refused.returncode == 1 and "--batch-size 16 (now --batch-size 64)" in refused.stderr


def test_a_report_says_which_records_of_the_folder_it_leaves_out(tmp_path):
    write_record(tmp_path, NAME)
    write_record(tmp_path, "Pendulum-v1__maper__1")
    sweep(tmp_path, "--report-only")
    assert "the folder has other records too: maper (1)" in (tmp_path / "results.md").read_text()


def test_a_run_stopped_during_its_start_up_is_interrupted_and_runs_again_without_a_retry(tmp_path):
    """SIGTERM to the driver while its run still imports (before the run's handler is installed): the run dies of
    the signal (exit -15); it is recorded as interrupted, not failed, and the re-issued sweep runs it."""
    driver = subprocess.Popen(command(tmp_path, "--retries", "2"), cwd=ROOT, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, start_new_session=True)
    log = tmp_path / "logs" / f"{NAME}.log"
    wait_for(lambda: log.exists() and "attempt 1" in log.read_text(), seconds=60)
    driver.send_signal(signal.SIGTERM)  # within ~0.1 s of the run's start: it is importing torch
    output, _ = driver.communicate(timeout=120)
    stopped = record(tmp_path)
    assert stopped["returncode"] == -signal.SIGTERM, output  # it did die in its start-up
    assert stopped["status"] == "interrupted" and stopped["attempts"] == 1 and driver.returncode == 143, output
    again = sweep(tmp_path)
    assert "1 runs, 0 already done, 1 to run" in again.stdout
    assert record(tmp_path)["status"] == "finished" and record(tmp_path)["attempts"] == 1


def test_a_job_the_cluster_lost_goes_through_the_retries(tmp_path, monkeypatch):
    """launch raises when the cluster loses a job (a dead node, a cancelled job): that attempt has failed and the run
    is tried again; without run_one's handler the exception would end the sweep."""
    real, calls = run.launch, []

    def lost_once(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("submitit: job 42 lost its node\nUncompletedJobError: node-7 died")
        return real(*args, **kwargs)

    monkeypatch.setattr(run, "launch", lost_once)
    monkeypatch.setattr(sys, "argv", command(tmp_path, "--retries", "1")[1:])
    monkeypatch.chdir(ROOT)
    run.main()
    done = record(tmp_path)
    assert done["status"] == "finished" and done["attempts"] == 2 and len(calls) == 2


def test_the_record_is_written_before_delete_checkpoints_removes_the_checkpoint(tmp_path, monkeypatch):
    real, seen = run.write_atomically, []
    saved = tmp_path / "runs" / NAME / "maper_sac.pt"

    def write(path, text):
        if path.parent.name == "records":
            seen.append(saved.exists())  # the checkpoint is still there while the record is written
        real(path, text)

    monkeypatch.setattr(run, "write_atomically", write)
    monkeypatch.setattr(sys, "argv", command(tmp_path, "--delete-checkpoints",
                                             extra=FLAGS + " --checkpoint-frequency 100")[1:])
    monkeypatch.chdir(ROOT)
    run.main()
    assert seen == [True] and not saved.exists() and record(tmp_path)["status"] == "finished"


def corrupt(path, length=4000):
    """Up to 4,000 bytes of 0xff written into the middle of a checkpoint's largest tensor (its data, not the zip's
    headers: the file still reads, only its content is wrong)."""
    import zipfile

    with zipfile.ZipFile(path) as archive:
        info = max((i for i in archive.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    data = bytearray(path.read_bytes())
    name_length, extra_length = int.from_bytes(data[info.header_offset + 26:info.header_offset + 28], "little"), \
        int.from_bytes(data[info.header_offset + 28:info.header_offset + 30], "little")
    first = info.header_offset + 30 + name_length + extra_length  # the local header, then the stored bytes
    length = min(length, info.file_size // 2)
    start = first + info.file_size // 2 - length // 2
    data[start:start + length] = b"\xff" * length
    path.write_bytes(bytes(data))


def test_a_corrupt_checkpoint_is_never_resumed_from_the_driver_falls_back_or_starts_afresh(tmp_path):
    extra = FLAGS + " --checkpoint-frequency 100 --save-buffer"
    sweep(tmp_path, steps=400, extra=extra)  # leaves maper_sac.pt (step 400) and maper_sac.prev.pt (step 300)
    folder = tmp_path / "runs" / NAME
    assert common_checkpoint().saved_step(folder / "maper_sac.prev.pt") == 300
    (tmp_path / "records" / f"{NAME}.json").unlink()  # as if the run had died after its checkpoint
    corrupt(folder / "maper_sac.pt")
    assert common_checkpoint().saved_step(folder / "maper_sac.pt") == 400  # its step still reads: only the checksum tells
    result = sweep(tmp_path, steps=400, extra=extra)
    assert "maper_sac.pt is corrupt: its content does not match the checksum written with it" in result.stdout
    assert "resuming from the good state before it" in result.stdout and (folder / "maper_sac.corrupt.pt").exists()
    assert record(tmp_path)["resumed_from"] == 300 and record(tmp_path)["status"] == "finished"
    # both corrupt: the run starts afresh, and what the earlier attempts left is moved aside, not deleted
    (tmp_path / "records" / f"{NAME}.json").unlink()
    corrupt(folder / "maper_sac.pt")
    corrupt(folder / "maper_sac.prev.pt")
    result = sweep(tmp_path, steps=400, extra=extra)
    assert result.stdout.count("is corrupt") == 2 and "starting afresh" in result.stdout, result.stdout
    aside = list((tmp_path / "set-aside").iterdir())
    assert len(aside) == 1 and any(aside[0].glob("events.*"))  # both corrupt files kept, each under its own name
    assert (aside[0] / "maper_sac.corrupt.pt").exists() and (aside[0] / "maper_sac.prev.corrupt.pt").exists()
    assert record(tmp_path)["resumed_from"] is None and record(tmp_path)["status"] == "finished"


def test_a_checkpoint_that_cannot_be_read_now_is_left_as_it_is(tmp_path, monkeypatch):
    """An I/O error while the driver checks a checkpoint (it may be good) fails the attempt and moves nothing."""
    folder = tmp_path / "runs" / NAME
    folder.mkdir(parents=True)
    (folder / "maper_sac.pt").write_bytes(b"whatever is there")

    def io_error(path):
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(run, "verified_step", io_error)
    monkeypatch.setattr(sys, "argv", command(tmp_path)[1:])
    monkeypatch.chdir(ROOT)
    with pytest.raises(SystemExit, match="run.py: 1 of 1 runs failed"):  # a failed run fails the call
        run.main()
    failed = record(tmp_path)
    assert failed["status"] == "failed" and "Input/output error" in failed["failure"]
    assert (folder / "maper_sac.pt").read_bytes() == b"whatever is there" and not (tmp_path / "set-aside").exists()


def test_the_driver_reads_a_checkpoint_memory_mapped(tmp_path, monkeypatch):
    """Checking a checkpoint (0.7 GB for Rainbow with its replay) must not load it into memory: every torch.load the
    driver's checks make is memory-mapped."""
    import common.checkpoint as checkpoint

    checkpoint.save(dict(script="maper_sac.py", args={}, global_step=7, w=torch.zeros(10)), tmp_path / "c.pt")
    real, calls = torch.load, []
    monkeypatch.setattr(torch, "load", lambda *a, **k: calls.append(k.get("mmap")) or real(*a, **k))
    assert run.verified_step(tmp_path / "c.pt") == 7 and checkpoint.saved_step(tmp_path / "c.pt") == 7
    assert calls == [True, True]


def common_checkpoint():
    import common.checkpoint

    return common.checkpoint


def test_a_stopped_ray_sweep_stops_its_runs_and_waits_for_their_checkpoints(tmp_path):
    """Ray's cancel raises KeyboardInterrupt in the task between bytecodes; the task then stops its run, which
    checkpoints. The driver, stopped, exits once the run has (not when the run would have finished)."""
    extra = FLAGS + " --checkpoint-frequency 100 --save-buffer"
    driver = subprocess.Popen(command(tmp_path, "--backend", "ray", "--cpus-per-run", "1", steps=STOPPED_STEPS,
                                      extra=extra), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              start_new_session=True)
    checkpoint = tmp_path / "runs" / NAME / "maper_sac.pt"
    wait_for(checkpoint.exists, seconds=240)
    driver.send_signal(signal.SIGTERM)
    output, _ = driver.communicate(timeout=120)
    assert driver.returncode == 143, output[-3000:]
    log = (tmp_path / "logs" / f"{NAME}.log").read_text()
    assert "stopped by SIGTERM" in log and f"done: {STOPPED_STEPS} steps" not in log, log[-2000:]
    stopped = record(tmp_path)
    assert stopped["status"] == "interrupted" and stopped["returncode"] == 143
    assert 0 < torch.load(checkpoint, weights_only=True)["global_step"] < STOPPED_STEPS


def test_a_report_of_a_folder_needs_only_the_folder(tmp_path):
    """--report-only with no --script, --env-ids or --total-timesteps: the records' own commands are the runs."""
    write_record(tmp_path, NAME)
    write_record(tmp_path, "Pendulum-v1__maper__1", curve=[[300, -500.0]])
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "run.py"), "--report-only", "--out", str(tmp_path)],
                            cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    table = (tmp_path / "results.md").read_text()
    assert "| Pendulum-v1 | per | 1/1 | -1000.0 |" in table and "| Pendulum-v1 | maper | 1/1 | -500.0 |" in table
    refused = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "run.py"), "--out", str(tmp_path)], cwd=ROOT,
                             capture_output=True, text=True, timeout=300)
    assert refused.returncode == 2 and "--report-only alone reads them" in refused.stderr


def test_max_runs_starts_only_the_first_runs_still_to_do_and_the_next_call_goes_on(tmp_path):
    first = sweep(tmp_path, "--max-runs", "1", modes=("per", "uniform"))
    assert "2 runs, 0 already done, 1 to run" in first.stdout, first.stdout
    assert "1 left for a later call (--max-runs 1): Pendulum-v1__uniform__1" in first.stdout, first.stdout
    assert sorted(p.name for p in (tmp_path / "records").iterdir()) == [f"{NAME}.json"]  # seeds outer, modes inner
    second = sweep(tmp_path, "--max-runs", "1", modes=("per", "uniform"))
    assert "2 runs, 1 already done, 1 to run, 1 at a time" in second.stdout, second.stdout
    assert "left for a later call" not in second.stdout
    assert record(tmp_path, "Pendulum-v1__uniform__1")["status"] == "finished"
    refused = sweep(tmp_path, "--max-runs", "0", check=False)
    assert refused.returncode == 2 and "--max-runs must be positive (got 0)" in refused.stderr
