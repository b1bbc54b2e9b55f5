"""benchmarks/: the aggregate statistics against hand computations, and a sweep of run.py that is
issued twice (the second time it runs only what is missing)."""

import csv
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import time
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT
from helpers import run_script

import aggregate  # benchmarks/ (and its diagnostics/) are on the path: pytest.ini

# two envs, two modes, two seeds; min-max bounds per env: A (0, 10), B (5, 10)
SCORES = {("A", "x"): {1: 0.0, 2: 10.0}, ("B", "x"): {1: 5.0, 2: 5.0},
          ("A", "y"): {1: 10.0, 2: 10.0}, ("B", "y"): {1: 10.0, 2: 10.0}}


def test_normalisation_by_min_max_and_by_reference():
    minmax = aggregate.normaliser(SCORES, None)
    assert minmax("A", 5.0) == 0.5 and minmax("B", 7.5) == 0.5
    by_reference = aggregate.normaliser(SCORES, {"A": (0.0, 20.0)})  # B keeps its min-max bounds
    assert by_reference("A", 5.0) == 0.25 and by_reference("B", 7.5) == 0.5


def test_aggregates_against_hand_computation():
    matrices = aggregate.score_matrices(SCORES, aggregate.normaliser(SCORES, None), ["A", "B"], ["x", "y"])
    np.testing.assert_array_equal(matrices["x"], [[0.0, 0.0], [1.0, 0.0]])  # seeds x envs
    stats = aggregate.aggregates(matrices)
    # x's four scores 0, 0, 1, 0: the IQM drops one from each end of 0, 0, 0, 1 and averages 0, 0
    assert stats["x"]["IQM"][0] == 0.0 and stats["x"]["mean"][0] == 0.25
    assert stats["y"]["IQM"] == (1.0, 1.0, 1.0) and stats["y"]["mean"] == (1.0, 1.0, 1.0)
    low, high = stats["x"]["mean"][1:]
    assert 0.0 <= low <= 0.25 <= high <= 0.5  # resampling seeds within each env: the mean lies in [0, 0.5]
    # P(y > x) per env, ties counting half: A: y = 1, 1 against x = 0, 1 -> (2 + 0.5 * 2) / 4; B: 1
    assert aggregate.improvement(matrices, "y", "x")[0] == pytest.approx((0.75 + 1.0) / 2)
    per_env = aggregate.per_env_intervals(SCORES)
    assert per_env["B", "x"] == (5.0, 5.0, 5.0, 2)
    mean, low, high, runs = per_env["A", "x"]
    assert mean == 5.0 and 0.0 <= low <= 5.0 <= high <= 10.0 and runs == 2


def test_table_c3_divides_each_modes_mean_score_by_maper_and_prints_the_published_row():
    matrices = aggregate.score_matrices(SCORES, aggregate.normaliser(SCORES, None), ["A", "B"], ["x", "y"])
    point, low, high = aggregate.relative(matrices, "x", to="y")
    assert point == 0.25  # x's mean 0.25 (above) over y's 1.0
    assert 0.0 <= low <= 0.25 <= high <= 0.5  # y is 1 in every resample, x's mean stays in [0, 0.5]
    scores = {(env, "maper" if mode == "y" else "uniform"): runs for (env, mode), runs in SCORES.items()}
    text, _ = aggregate.report(scores, ["A", "B"], ["maper", "uniform"], None, "min-max", {"maper": 1.0, "uniform": 0.68})
    assert "| uniform | 0.250 [" in text and text.rstrip().endswith("| 0.68 |")
    assert "| maper | 1.000 [1.000, 1.000] | 1.00 |" in text


def test_only_seeds_that_every_env_has_enter_the_aggregates():
    scores = {**SCORES, ("A", "x"): {1: 0.0, 2: 10.0, 3: 4.0}}  # seed 3 has no result on B
    matrices = aggregate.score_matrices(scores, aggregate.normaliser(scores, None), ["A", "B"], ["x"])
    assert matrices["x"].shape == (2, 2)



def test_raw_returns_of_one_env_are_compared_as_they_are_and_two_envs_are_refused(tmp_path):
    (tmp_path / "records").mkdir()
    # x's mean evaluation returns 20 and 40 (curves 10, 30 and 30, 50), y's 100 and 100
    for mode, seed, curve in (("x", 1, [10.0, 30.0]), ("x", 2, [30.0, 50.0]), ("y", 1, [100.0, 100.0]), ("y", 2, [90.0, 110.0])):
        record = dict(env_id="Env-v0", mode=mode, seed=seed, returncode=0, curve=[[100, curve[0]], [200, curve[1]]])
        (tmp_path / "records" / f"Env-v0__{mode}__{seed}.json").write_text(json.dumps(record))
    command = [sys.executable, str(ROOT / "benchmarks" / "aggregate.py"), "--results", str(tmp_path), "--score", "mean",
               "--reference", "raw"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    text = (tmp_path / "aggregate.md").read_text()
    assert "| Env-v0 | x | 2 | 30.0 [20.0, 40.0] | 30.000 |" in text  # the mean of 20 and 40, not rescaled
    assert "| y | 2 | 100.000 [100.000, 100.000] | 100.000 [100.000, 100.000] |" in text
    assert "P(x > y) = 0.000 [0.000, 0.000]" in text
    record = dict(env_id="Other-v0", mode="x", seed=1, returncode=0, curve=[[100, 1.0]])
    (tmp_path / "records" / "Other-v0__x__1.json").write_text(json.dumps(record))
    result = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert result.returncode == 2 and "pools the returns of one env only" in result.stderr

FLAGS = ("--learning-starts 200 --batch-size 16 --hidden-sizes 16 16 --train-frequency 50 --gradient-steps 5 "
         "--loss-window 5 --eval-frequency 300 --eval-episodes 1 --no-cuda")


def sweep(out, *modes, extra="", options=(), returncode=0):
    command = [sys.executable, str(ROOT / "benchmarks" / "run.py"), "--script", "maper_sac.py", "--env-ids",
               "Pendulum-v1", "--modes", *modes, "--seeds", "1", "--total-timesteps", "300", "--workers", "1",
               "--out", str(out), f"--extra={FLAGS} {extra}", *options]
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == returncode, result.stderr[-2000:]
    return result.stdout


def test_a_sweep_issued_again_runs_only_what_is_missing(tmp_path):
    out = sweep(tmp_path, "uniform")
    assert "1 runs, 0 already done, 1 to run" in out
    record = json.loads((tmp_path / "records" / "Pendulum-v1__uniform__1.json").read_text())
    assert record["returncode"] == 0 and record["seed"] == 1 and len(record["curve"]) == 1
    assert record["commit"] and "--replay uniform" in record["command"]
    # the learning signals, thinned, outlive the run's TensorBoard folder
    assert "losses/qf_loss" in record["learning"] and "eval/episodic_return" not in record["learning"]
    assert "eval/q_estimate" in record["learning"] and "eval/discounted_return" in record["learning"]  # Figure 1(c)
    assert all(0 < len(series) <= 100 for series in record["learning"].values())
    assert record["timing"] == {}  # SAC logs no time/* series (MBPO's records keep theirs)
    # provenance, beside the run's logs and in its record; the CPU as /proc/cpuinfo names it, by hand
    cpuinfo = Path("/proc/cpuinfo").read_text()
    name = next(line.split(":", 1)[1].strip() for line in cpuinfo.splitlines() if line.startswith("model name"))
    assert record["cpu_model"].startswith(f"{name} (family ")
    provenance = json.loads((tmp_path / "runs" / "Pendulum-v1__uniform__1" / "run.json").read_text())
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    assert provenance["commit"] == record["commit"] == head and isinstance(provenance["dirty"], bool)
    assert provenance["packages"]["torch"] == version("torch") and provenance["packages"]["gymnasium"] == version("gymnasium")
    assert provenance["python"] == platform.python_version() and provenance["device"] == "cpu"
    assert provenance["returncode"] == 0 and provenance["start"] <= provenance["end"] and provenance["host"]
    assert provenance["command"] == record["command"]
    # a run that died left a folder and no record: it is started afresh, the finished one is skipped
    (tmp_path / "runs" / "Pendulum-v1__per__1").mkdir()
    (tmp_path / "runs" / "Pendulum-v1__per__1" / "stale").write_text("from the run that died")
    out = sweep(tmp_path, "uniform", "per")
    assert "2 runs, 1 already done, 1 to run" in out
    assert not (tmp_path / "runs" / "Pendulum-v1__per__1" / "stale").exists()
    assert json.loads((tmp_path / "records" / "Pendulum-v1__uniform__1.json").read_text()) == record
    rows = (tmp_path / "results.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[1].startswith("Pendulum-v1,uniform,1,") and rows[2].startswith("Pendulum-v1,per,1,")
    assert rows[0].endswith(",commit,dirty") and head in rows[1] and head in rows[2]
    # a report of a folder whose runs are gone but for results.csv (as before records existed) refuses to drop them
    (tmp_path / "records" / "Pendulum-v1__per__1.json").unlink()
    shutil.rmtree(tmp_path / "runs" / "Pendulum-v1__per__1")
    before = {name: (tmp_path / name).read_bytes() for name in ("results.csv", "results.md")}
    command = [sys.executable, str(ROOT / "benchmarks" / "run.py"), "--script", "maper_sac.py", "--env-ids", "Pendulum-v1",
               "--modes", "uniform", "per", "--seeds", "1", "--total-timesteps", "300", "--out", str(tmp_path),
               f"--extra={FLAGS} ", "--report-only"]
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode != 0 and "Pendulum-v1__per__1" in result.stderr and "nothing was written" in result.stderr
    assert {name: (tmp_path / name).read_bytes() for name in before} == before


def test_a_run_that_died_is_resumed_from_its_checkpoint(tmp_path):
    extra = "--checkpoint-frequency 100 --save-buffer"
    # the run died after step 250 and left its checkpoint (no evaluation yet)
    run_script("maper_sac.py", tmp_path, "--env-id", "Pendulum-v1", *FLAGS.split(), *extra.split(), "--replay", "per",
               "--model-heads", "none", "--seed", "1", "--total-timesteps", "250", "--eval-episodes", "0", "--run-name", "Pendulum-v1__per__1")
    saved = tmp_path / "runs" / "Pendulum-v1__per__1" / "maper_sac.pt"
    assert saved.exists()
    out = sweep(tmp_path, "per", extra=extra, options=["--delete-checkpoints"])
    assert "1 runs, 0 already done, 1 to run" in out
    record = json.loads((tmp_path / "records" / "Pendulum-v1__per__1.json").read_text())
    assert record["returncode"] == 0 and record["resumed_from"] == 250 and f"--resume {saved}" in record["command"]
    assert [step for step, _ in record["curve"]] == [300]  # the evaluation at the end of the resumed run
    assert not saved.exists()  # --delete-checkpoints: gone once the run has finished


def test_figure1_reads_the_runs_and_gives_its_numbers(tmp_path):
    from torch.utils.tensorboard import SummaryWriter

    # TD errors at steps 100..400; the peak is sought from step 200 on (--warmup 100):
    # a: peak 4 at 200, below 2 at 400; b: peak 1 at 200, below 0.5 at 300; c: the early 5 is warm-up,
    # peak 2 at 300, below 1 at 400 (without the warm-up it would be 200)
    td = {"a": [1.0, 4.0, 3.0, 1.2], "b": [1.0, 1.0, 0.4, 0.4], "c": [5.0, 1.0, 2.0, 0.8]}
    for mode in td:
        for seed in (1, 2):
            writer = SummaryWriter(tmp_path / "runs" / f"Env-v0__{mode}__{seed}")
            for i, value in enumerate(td[mode]):
                writer.add_scalar("losses/td_error", value, 100 * (i + 1))
            for step, q, g in ((200, 10.0 + seed, 8.0), (400, 9.0, 9.0 + seed)):
                writer.add_scalar("eval/q_estimate", q, step)
                writer.add_scalar("eval/discounted_return", g, step)
                writer.add_scalar("eval/episodic_return", 100.0 * seed, step)
            writer.close()
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "reports" / "figure1.py"), "--out", str(tmp_path),
                             "--smooth", "1", "--at", "200", "400", "--warmup", "100"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    rows = (tmp_path / "figure1.md").read_text().splitlines()
    # TD error at 200 and 400; Q - G: at 200 the seeds' means 11.5 - 8, at 400 9 - 10.5; final return the mean of 100 and 200
    assert rows[2] == "| a | 2 | 4 | 1.2 | 400 | +3.5 | -1.5 | 150.0 |"
    assert rows[3] == "| b | 2 | 1 | 0.4 | 300 | +3.5 | -1.5 | 150.0 |"
    assert rows[4] == "| c | 2 | 1 | 0.8 | 400 | +3.5 | -1.5 | 150.0 |"
    # each seed alone: seed 1's Q - G is 11 - 8 at 200 and 9 - 10 at 400, seed 2's 12 - 8 and 9 - 11; its own final return
    assert rows[10] == "| a | 1 | 4 | 1.2 | 400 | +3.0 | -1.0 | 100.0 |"
    assert rows[11] == "| a | 2 | 4 | 1.2 | 400 | +4.0 | -2.0 | 200.0 |"
    assert rows[15] == "| c | 2 | 1 | 0.8 | 400 | +4.0 | -2.0 | 200.0 |" and len(rows) == 16
    assert (tmp_path / "figure1.png").stat().st_size > 10_000
    # the same runs as records (what outlives the TensorBoard folders): the same numbers
    (tmp_path / "records").mkdir()
    for mode in td:
        for seed in (1, 2):
            learning = {"losses/td_error": [[100 * (i + 1), v] for i, v in enumerate(td[mode])],
                        "eval/q_estimate": [[200, 10.0 + seed], [400, 9.0]],
                        "eval/discounted_return": [[200, 8.0], [400, 9.0 + seed]]}
            record = dict(mode=mode, seed=seed, returncode=0, curve=[[200, 100.0 * seed], [400, 100.0 * seed]],
                          learning=learning)
            (tmp_path / "records" / f"Env-v0__{mode}__{seed}.json").write_text(json.dumps(record))
    peer = dict(mode="sb3", seed=1, returncode=0, curve=[[200, 50.0], [400, 60.0]])  # no learning signals: no row
    (tmp_path / "records" / "Env-v0__sb3__1.json").write_text(json.dumps(peer))
    result = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "reports" / "figure1.py"), "--out", str(tmp_path),
                             "--smooth", "1", "--at", "200", "400", "--warmup", "100", "--from-records"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert (tmp_path / "figure1.md").read_text().splitlines() == rows
    # the figure's title: the algorithm from a record's command, the env from the records and run folders, the seeds read
    import figure1

    runs = figure1.read_records(tmp_path)
    assert figure1.title(tmp_path, runs) == "Figure 1: runs on Env-v0, a 2 seeds, b 2 seeds, c 2 seeds"
    record = json.loads((tmp_path / "records" / "Env-v0__a__1.json").read_text())
    record.update(env_id="Env-v0", command="python /x/maper_sac.py --seed 1")
    (tmp_path / "records" / "Env-v0__a__1.json").write_text(json.dumps(record))
    assert list(runs["a"]) == [1, 2]
    assert list(figure1.in_order({"maper": {}, "b": {}, "uniform": {}, "a": {}, "per": {}})) == ["uniform", "per", "maper", "a", "b"]
    assert figure1.title(tmp_path, {"a": {1: runs["a"][1]}}) == "Figure 1: SAC on Env-v0, a 1 seed"


def results_without_timings(out) -> list:
    with open(out / "results.csv") as f:
        return [{k: v for k, v in row.items() if k in ("env_id", "mode", "seed", "final_eval", "returncode")}
                for row in csv.DictReader(f)]


def test_the_same_sweep_gives_the_same_results_on_every_backend(tmp_path):
    """2 seeds of a few hundred steps (2 at a time), run here, as Ray tasks on a local Ray cluster started by
    run.py, and as jobs of submitit's local executor (the Slurm backend without Slurm)."""
    results = {}
    for backend, options in (("local", []), ("ray", ["--backend", "ray"]),
                             ("slurm", ["--backend", "slurm", "--slurm-cluster", "local", "--cpus-per-run", "1"])):
        out = tmp_path / backend
        command = [sys.executable, str(ROOT / "benchmarks" / "run.py"), "--script", "maper_sac.py", "--env-ids",
                   "Pendulum-v1", "--modes", "per", "--seeds", "1", "2",
                   "--total-timesteps", "250", "--workers", "2", "--out", str(out), *options,
                   "--extra=--learning-starts 200 --batch-size 16 --hidden-sizes 16 16 --train-frequency 50 "
                   "--gradient-steps 5 --loss-window 5 --eval-episodes 1 --no-cuda"]
        result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=900)
        assert result.returncode == 0, (backend, result.stderr[-3000:])
        results[backend] = results_without_timings(out)
    assert len(results["local"]) == 2 and all(row["returncode"] == "0" for row in results["local"])
    assert results["ray"] == results["local"] and results["slurm"] == results["local"]


def test_a_failing_run_is_retried_and_then_recorded_as_failed(tmp_path):
    out = sweep(tmp_path, "uniform", extra="--learning-rate -1", options=["--retries", "2"], returncode=1)  # refused at start-up
    record = json.loads((tmp_path / "records" / "Pendulum-v1__uniform__1.json").read_text())
    assert record["returncode"] == 1 and record["attempts"] == 3 and "exit 1" in out
    assert "--learning-rate" in (tmp_path / "logs" / "Pendulum-v1__uniform__1.log").read_text()


def test_a_sweep_killed_half_way_finishes_when_issued_again(tmp_path):
    command = [sys.executable, str(ROOT / "benchmarks" / "run.py"), "--script", "maper_sac.py", "--env-ids",
               "Pendulum-v1", "--modes", "uniform", "per", "--seeds", "1", "--total-timesteps", "300", "--workers", "1",
               "--out", str(tmp_path), f"--extra={FLAGS} --checkpoint-frequency 100 --save-buffer"]
    sweep_process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     start_new_session=True)
    first = tmp_path / "records" / "Pendulum-v1__uniform__1.json"
    deadline = time.time() + 300
    while time.time() < deadline and not first.exists():
        time.sleep(0.2)
    os.killpg(sweep_process.pid, signal.SIGKILL)  # the runner and its run, at once: no record, maybe a checkpoint
    sweep_process.wait()
    done = json.loads(first.read_text())
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0 and "2 runs, 1 already done, 1 to run" in result.stdout, result.stdout[-2000:]
    assert json.loads(first.read_text()) == done  # not run again
    second = json.loads((tmp_path / "records" / "Pendulum-v1__per__1.json").read_text())
    assert second["returncode"] == 0 and [step for step, _ in second["curve"]][-1] == 300


def test_curve_interval_is_the_mean_over_seeds_with_a_bootstrap_band():
    values = np.array([[0.0, 1.0, 2.0], [2.0, 1.0, 4.0]])  # two seeds, three steps
    mean, low, high = aggregate.curve_interval(values)
    np.testing.assert_allclose(mean, [1.0, 1.0, 3.0])
    np.testing.assert_allclose(low, [0.0, 1.0, 2.0])  # resampling two seeds: both from one seed at worst
    np.testing.assert_allclose(high, [2.0, 1.0, 4.0])


def test_sparse_pendulum_states_counts_upright_runs_within_episodes():
    import sparse_pendulum_states

    # episode 1: upright for its last 150 steps; episode 2: upright for its first 120 and then 10 more
    mask = np.r_[np.zeros(50, bool), np.ones(150, bool), np.ones(120, bool), np.zeros(10, bool), np.ones(10, bool),
                 np.zeros(60, bool)]
    assert sparse_pendulum_states.longest_run(mask) == 150  # not 270: an episode ends at step 200
    assert sparse_pendulum_states.longest_run(mask[200:]) == 120
    assert sparse_pendulum_states.longest_run(np.zeros(400, bool)) == 0


def test_compare_runs_bins_by_env_step():
    import compare_runs
    points = [(0, 1.0), (10, 3.0), (50, 5.0), (99, 7.0), (100, 9.0), (150, 100.0)]  # 150 is past the end
    means = compare_runs.binned_means(points, np.linspace(0, 100, 3))  # bins [0, 50), [50, 100]
    assert means == [2.0, 7.0]
    assert np.isnan(compare_runs.binned_means([(80, 1.0)], np.linspace(0, 100, 3))[0])  # an empty bin


@pytest.mark.filterwarnings("ignore:An input array is constant")  # the model terms of the first case are all 0
def test_rainbow_priorities_compares_the_two_sampling_rules_by_hand():
    import rainbow_priorities
    ce = np.array([1.0, 1.0, 2.0, 4.0])
    same = rainbow_priorities.compare(np.array([1.0, 0.0, 0.0]), np.stack([ce, ce, ce]), alpha=1.0, eps=0.0)
    assert same["tv"] == 0.0 and same["top_overlap"] == 1.0 and same["rho_sigma"] == 1.0
    # sigma = CE + 2 * [0, 1, 0, 0] = [1, 3, 2, 4]: P_PER = [1, 1, 2, 4] / 8, P_MaPER = [1, 3, 2, 4] / 10
    moved = rainbow_priorities.compare(np.array([1.0, 2.0, 0.0]), np.stack([ce, [0.0, 1.0, 0.0, 0.0], ce]), 1.0, 0.0)
    assert np.isclose(moved["tv"], 0.5 * (abs(1 / 8 - 1 / 10) + abs(1 / 8 - 3 / 10) + abs(2 / 8 - 2 / 10) + abs(4 / 8 - 4 / 10)))
    np.testing.assert_allclose(moved["mean"], [2.0, 0.5, 0.0])
    assert moved["top_overlap"] == 1.0  # the top 10% of four is one transition: the CE of 4 in both
    ranked = np.array([1.0, 2.0, 3.0, 4.0])  # sigma = [1, 2, 5, 4]: the top one moves, the bottom one does not
    swapped = rainbow_priorities.compare(np.array([1.0, 1.0, 0.0]), np.stack([ranked, [0.0, 0.0, 2.0, 0.0], ranked]), 1.0, 0.0)
    assert swapped["top_overlap"] == 0.0 and np.isclose(swapped["rho_sigma"], 0.8)  # ranks 1 2 3 4 against 1 2 4 3


def test_a_record_thins_a_long_series_to_chunk_means_at_each_chunks_last_step():
    import run
    series = [(10 * i, float(i)) for i in range(250)]  # 250 points into 100 chunks: 50 of 3, then 50 of 2
    thin = run.thinned(series)
    assert len(thin) == 100
    assert thin[0] == [20, 1.0] and thin[49] == [1490, 148.0]  # steps 0-20 (values 0, 1, 2); 147-149
    assert thin[50] == [1510, 150.5] and thin[-1] == [2490, 248.5]  # values 150, 151; 248, 249
    assert run.thinned(series[:7]) == [[10 * i, float(i)] for i in range(7)]  # short series: as they are
    assert run.thinned([]) == []


def test_provenance_calls_a_tree_dirty_for_code_changes_and_not_for_its_own_reports(tmp_path, monkeypatch):
    import run
    def git(*a):
        subprocess.run(["git", *a], cwd=tmp_path, check=True, capture_output=True)
    (tmp_path / "benchmarks" / "results").mkdir(parents=True)
    (tmp_path / "script.py").write_text("x = 1\n")
    (tmp_path / "benchmarks" / "results" / "report.md").write_text("old\n")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c")
    monkeypatch.setattr(run, "ROOT", tmp_path)
    assert not run.git_commit().endswith("+dirty")
    (tmp_path / "benchmarks" / "results" / "report.md").write_text("new\n")  # what a sweep rewrites
    (tmp_path / "untracked.py").write_text("")
    assert not run.git_commit().endswith("+dirty")
    (tmp_path / "script.py").write_text("x = 2\n")
    assert run.git_commit().endswith("+dirty")


def test_variants_in_several_folders_are_compared_on_the_envs_asked_for(tmp_path, monkeypatch, capsys):
    def record(folder, env, mode, seed, score):
        (tmp_path / folder / "records").mkdir(parents=True, exist_ok=True)
        (tmp_path / folder / "records" / f"{env}__{mode}__{seed}.json").write_text(json.dumps(
            dict(env_id=env, mode=mode, seed=seed, returncode=0, curve=[[100, score]])))
    for seed, (a, b, c) in enumerate([(0.0, 10.0, 5.0), (2.0, 8.0, 5.0)], start=1):
        record("base", "E", "per", seed, a)
        record("base", "E", "maper", seed, b)
        record("base", "F", "maper", seed, 1.0)  # an env the other folder lacks
        record("variant", "E", "maper", seed, c)
    merged = aggregate.load_folders([tmp_path / "base", tmp_path / "variant"])
    assert merged["E", "per"] == {1: 0.0, 2: 2.0}  # in one folder only: its own name
    assert merged["E", "maper@base"] == {1: 10.0, 2: 8.0} and merged["E", "maper@variant"] == {1: 5.0, 2: 5.0}
    command = ["aggregate.py", "--results", str(tmp_path / "base"), str(tmp_path / "variant")]
    monkeypatch.setattr(sys, "argv", command)
    with pytest.raises(SystemExit):
        aggregate.main()
    assert "--out" in capsys.readouterr().err
    out = tmp_path / "variants.md"
    monkeypatch.setattr(sys, "argv", command + ["--envs", "E", "--out", str(out)])
    aggregate.main()
    text = out.read_text()
    # min-max bounds over E's runs (0, 10): maper@base's mean 9 -> 0.9; F is left out, so every mode counts
    assert "| E | maper@base | 2 | 9.0 [" in text and "| 0.900 |" in text and "| F |" not in text
    assert "P(maper@base > maper@variant) = 1.000" in text and (tmp_path / "variants_profile.png").exists()
    # --modes: only those modes, though the folders hold more; the report's first line is the command that made it
    asked = ["--envs", "E", "--modes", "maper@base", "per", "--out", str(out)]
    monkeypatch.setattr(sys, "argv", command + asked)
    aggregate.main()
    text = out.read_text()
    assert text.splitlines()[0] == "`python benchmarks/aggregate.py " + " ".join(command[1:] + asked) + "`"
    assert "| E | maper@base |" in text and "| E | per |" in text and "maper@variant" not in text
    assert "P(maper@base > per) = 1.000" in text
    monkeypatch.setattr(sys, "argv", command + ["--modes", "maper", "--out", str(out)])  # not a name the report uses
    with pytest.raises(SystemExit):
        aggregate.main()
    assert "maper@base" in capsys.readouterr().err  # the error names the modes there are


def test_the_rainbow_step_benchmark_clocks_each_phase_once_in_order():
    import rainbow_step

    agent = rainbow_step.make_agent(rainbow_step.m, "maper", "both", stored=1_500, extra={})
    clock = []
    rainbow_step.gradient_step(agent, clock)
    assert len(clock) == len(rainbow_step.PHASES) + 1
    assert np.all(np.diff(clock) > 0)


def test_the_random_policy_score_is_repeatable_and_merges_into_its_file(tmp_path):
    import random_policy

    first, again = random_policy.random_returns("Pendulum-v1", 3, 7), random_policy.random_returns("Pendulum-v1", 3, 7)
    assert first == again and len(set(first)) == 3 and all(-2000 < r < 0 for r in first)
    out = tmp_path / "random.json"
    out.write_text(json.dumps({"Other-v0": {"mean": 1.0}}))
    subprocess.run([sys.executable, str(ROOT / "benchmarks" / "diagnostics" / "random_policy.py"), "--env-ids", "Pendulum-v1",
                    "--episodes", "3", "--seed", "7", "--out", str(out)], check=True, capture_output=True)
    scores = json.loads(out.read_text())
    assert scores["Other-v0"] == {"mean": 1.0} and scores["Pendulum-v1"]["mean"] == pytest.approx(np.mean(first))


def test_no_two_files_of_benchmarks_import_each_other():
    import ast

    local = {path.stem: path for folder in ("", "reports") for path in (ROOT / "benchmarks" / folder).glob("*.py")}
    imports = {}
    for name, path in local.items():
        tree = ast.parse(path.read_text())
        found = {alias.name.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
        found |= {node.module.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module}
        imports[name] = found & set(local) - {name}
    assert imports["atari100k"] >= {"scores"} and imports["aggregate"] >= {"scores"}  # the published scores' one home
    pairs = sorted((a, b) for a in imports for b in imports[a] if a in imports.get(b, set()) and a < b)
    assert not pairs, pairs


def test_a_runs_score_is_its_final_or_its_mean_evaluation_and_cells_keep_their_folder(tmp_path):
    for cell, curve in (("td3_hopper", [[10, 0.0], [20, 10.0], [30, 2.0]]), ("sac_hopper", [[10, 4.0], [20, 8.0]])):
        (tmp_path / cell / "records").mkdir(parents=True)
        record = dict(env_id="HopperBulletEnv-v0", mode="uniform", seed=1, returncode=0, curve=curve)
        (tmp_path / cell / "records" / "HopperBulletEnv-v0__uniform__1.json").write_text(json.dumps(record))
    assert aggregate.load_scores(tmp_path / "td3_hopper") == {("HopperBulletEnv-v0", "uniform"): {1: 2.0}}
    assert aggregate.load_scores(tmp_path / "td3_hopper", "mean") == {("HopperBulletEnv-v0", "uniform"): {1: 4.0}}
    folders = [tmp_path / "td3_hopper", tmp_path / "sac_hopper"]
    assert aggregate.load_folders(folders, "mean", cells=True) == {("td3_hopper", "uniform"): {1: 4.0},
                                                                    ("sac_hopper", "uniform"): {1: 6.0}}
    # a diagnostic's folder of the same name is the same cell: its seeds join the sweep's; a seed in both is refused
    (tmp_path / "more" / "td3_hopper" / "records").mkdir(parents=True)
    record = dict(env_id="HopperBulletEnv-v0", mode="uniform", seed=2, returncode=0, curve=[[10, 6.0], [20, 7.0]])
    (tmp_path / "more" / "td3_hopper" / "records" / "HopperBulletEnv-v0__uniform__2.json").write_text(json.dumps(record))
    folders.append(tmp_path / "more" / "td3_hopper")
    assert aggregate.load_folders(folders, cells=True)[("td3_hopper", "uniform")] == {1: 2.0, 2: 7.0}
    (tmp_path / "more" / "td3_hopper" / "records" / "HopperBulletEnv-v0__uniform__1.json").write_text(
        json.dumps(dict(record, seed=1)))
    with pytest.raises(ValueError, match="uniform seed 1 of cell td3_hopper is in two folders"):
        aggregate.load_folders(folders, cells=True)


def test_the_cell_report_tables_every_seed_and_checks_the_base_against_the_peer(tmp_path):
    import cells

    cell = tmp_path / "td3_hopper"
    (cell / "records").mkdir(parents=True)
    curves = {("sb3", 1): [[10, 100.0], [20, 100.0]], ("sb3", 2): [[10, 200.0], [20, 200.0]],
              ("sb3", 3): [[10, 300.0], [20, 300.0]], ("uniform", 1): [[10, 600.0], [20, 40.0]],
              ("uniform", 2): [[10, 600.0], [20, 60.0]], ("per", 1): [[10, 1.0], [20, 2.0]]}
    # wall-clock: uniform's runs took 10 and 20 min; sb3's seed 3 was resumed, so its time is its last attempt's
    # and is left out of the cost; per's record has none
    wall = {("uniform", 1): 600, ("uniform", 2): 1200, ("sb3", 1): 1800, ("sb3", 2): 2400, ("sb3", 3): 60}
    for (mode, seed), curve in curves.items():
        command = ("benchmarks/reports/peer_sb3.py --algo td3" if mode == "sb3" else "python /work/maper_td3.py") + " --seed 1"
        record = dict(env_id="HopperBulletEnv-v0", mode=mode, seed=seed, returncode=0, curve=curve, command=command,
                      resumed_from=10 if (mode, seed) == ("sb3", 3) else None, wall_s=wall.get((mode, seed)))
        (cell / "records" / f"HopperBulletEnv-v0__{mode}__{seed}.json").write_text(json.dumps(record))
    failed = dict(env_id="HopperBulletEnv-v0", mode="maper", seed=1, returncode=1, curve=[[10, 9.0]], wall_s=6000)
    (cell / "records" / "HopperBulletEnv-v0__maper__1.json").write_text(json.dumps(failed))
    text = cells.report([cell], tmp_path / "cells.md")
    rows = [line for line in text.splitlines() if line.startswith("| ") and "mode" not in line]
    assert rows == ["| sb3 | 3 | 200.0 ± 81.6 | 100 (1), 200 (2), 300 (3) | 200.0 ± 81.6 | 100 (1), 200 (2), 300 (3) "
                    "| 35 (2) |",
                    "| uniform | 2 | 50.0 ± 10.0 | 40 (1), 60 (2) | 325.0 ± 5.0 | 320 (1), 330 (2) | 15 (2) |",
                    "| per | 1 | 2.0 ± 0.0 | 2 (1) | 1.5 ± 0.0 | 2 (1) | n/a |"]  # peer first, failed runs left out
    # sb3's 95% bootstrap interval of the mean over 3 seeds: [100, 300] (all three resampled from one seed has
    # probability 1/27 > 2.5%): 50 is below it, 325 above it
    assert "base check, final return: uniform 50.0 is BELOW sb3's 95% interval [100.0, 300.0] (3 seeds)" in text
    assert "base check, mean evaluation return: uniform 325.0 is above sb3's 95% interval [100.0, 300.0]" in text
    assert (tmp_path / "td3_hopper_curves.png").stat().st_size > 10_000
    assert "![TD3, HopperBulletEnv-v0](td3_hopper_curves.png)" in text
    assert (tmp_path / "curves.png").stat().st_size > 10_000  # every cell, one panel each: the README's figure
    # the panels: titled by our script's algorithm and the env (the sb3 records' peer_sb3.py does not name it),
    # one curve per mode, seeds counted
    runs, _, title = cells.load_cell(cell)
    fig = cells.figure([(title, runs), ("another cell", {"per": runs["per"]})])
    assert [ax.get_title() for ax in fig.axes] == ["TD3, HopperBulletEnv-v0", "another cell"]
    assert [t.get_text() for t in fig.axes[0].get_legend().get_texts()] == ["sb3 (3 seeds)", "uniform (2 seeds)",
                                                                            "per (1 seed)"]
    assert fig.axes[0].lines[1].get_ydata().tolist() == [600.0, 50.0]  # uniform's mean over its seeds



def test_the_cell_report_gives_episode_lengths_and_forward_distances_where_records_keep_them(tmp_path):
    import cells

    cell = tmp_path / "sac_humanoid"
    (cell / "records").mkdir(parents=True)
    # uniform: seed 1 stands still (lengths 100 then 300, forward 0 then 0.2), seed 2 walks (100 then 100, 1 then 3)
    for seed, lengths, forwards in ((1, [100.0, 300.0], [0.0, 0.2]), (2, [100.0, 100.0], [1.0, 3.0])):
        record = dict(env_id="HumanoidBulletEnv-v0", mode="uniform", seed=seed, returncode=0, command="maper_sac.py",
                      curve=[[10, 1.0], [20, 2.0]], eval_lengths=[[10, lengths[0]], [20, lengths[1]]],
                      eval_forward=[[10, forwards[0]], [20, forwards[1]]])
        (cell / "records" / f"HumanoidBulletEnv-v0__uniform__{seed}.json").write_text(json.dumps(record))
    older = dict(env_id="HumanoidBulletEnv-v0", mode="maper", seed=1, returncode=0, curve=[[10, 1.0], [20, 2.0]])
    (cell / "records" / "HumanoidBulletEnv-v0__maper__1.json").write_text(json.dumps(older))  # kept no lengths
    text = cells.report([cell], tmp_path / "cells.md")
    # final lengths 300, 100: 200 +- 100; mean lengths 200, 100: 150 +- 50; final forward 0.2, 3: 1.60 +- 1.40;
    # mean forward 0.1, 2: 1.05 +- 0.95
    assert "| uniform | 2 | 200 ± 100 | 300 (1), 100 (2) | 150 ± 50 | 1.60 ± 1.40 | 1.05 ± 0.95 |" in text
    assert "| maper | 1 |" in text and text.count("| maper |") == 1  # in the returns' table only
    assert "base check" not in text  # no peer runs in this cell: nothing to check
    assert cells.gait_table({}, ["uniform"]) == []

def test_folders_of_one_name_are_one_cell_and_a_run_in_two_of_them_is_refused(tmp_path):
    import cells

    def record(parent, mode, seed, final):
        folder = tmp_path / parent / "td3_hopper" / "records"
        folder.mkdir(parents=True, exist_ok=True)
        run = dict(env_id="HopperBulletEnv-v0", mode=mode, seed=seed, returncode=0, curve=[[10, 0.0], [20, final]],
                   command="python maper_td3.py")
        (folder / f"HopperBulletEnv-v0__{mode}__{seed}.json").write_text(json.dumps(run))

    record("sweep", "per", 1, 30.0)
    record("sweep", "maper", 1, 10.0)
    record("diag", "per-squared", 1, 20.0)
    record("diag", "per-squared", 2, 40.0)
    folders = [tmp_path / "sweep" / "td3_hopper", tmp_path / "diag" / "td3_hopper"]
    text = cells.report(folders, tmp_path / "cells.md")
    assert text.count("## td3_hopper") == 1  # one cell, its modes from both folders
    rows = [line.split(" | ")[:3] for line in text.splitlines() if line.startswith("| ") and "mode" not in line]
    assert rows == [["| per", "1", "30.0 ± 0.0"], ["| maper", "1", "10.0 ± 0.0"], ["| per-squared", "2", "30.0 ± 10.0"]]
    assert (tmp_path / "td3_hopper_curves.png").exists()
    record("diag", "per", 1, 35.0)  # the same run in both folders: which to count is not the report's to guess
    with pytest.raises(SystemExit, match="per seed 1 of cell TD3, HopperBulletEnv-v0 is in two folders"):
        cells.report(folders, tmp_path / "cells.md")


@pytest.mark.parametrize("script, mode", [("maper_td3.py", ["--replay", "maper", "--model-heads", "both"]),
                                          ("maper_sac.py", ["--replay", "uniform", "--model-heads", "none"])])
def test_a_checkpoint_evaluated_again_gives_its_runs_last_evaluation_episode_by_episode(tmp_path, script, mode):
    from helpers import SMOKE, scalars

    import evaluate_checkpoint

    smoke = list(SMOKE)
    smoke[smoke.index("--eval-episodes") + 1] = "2"
    run_script(script, tmp_path, *smoke, *mode, "--seed", "3", "--run-name", "r", "--save-model")
    logged = scalars(tmp_path / "runs" / "r")["eval/episodic_return"][-1]
    # the run's own number of episodes (2) unless told otherwise
    result = evaluate_checkpoint.evaluate_checkpoint(str(tmp_path / "runs" / "r" / script.replace(".py", ".pt")))
    assert result["step"] == 600 and len(result["returns"]) == 2
    assert np.mean(result["returns"]) == pytest.approx(logged, rel=1e-6)


def test_the_same_scores_give_the_same_intervals_in_every_call():
    # rliable draws its resamples from numpy's global generator whatever random_state says; with 5 runs the
    # bounds move from one unseeded call to the next (3 runs have too few distinct resamples to show it)
    runs = np.array([[1627.0, 294.0, 2319.0, 2539.0, 2458.0], [1335.0, 1512.0, 1126.0, 1467.0, 1363.0]]).T
    first = aggregate.curve_interval(runs)
    np.random.seed(123)  # what a caller does to the global generator must not matter either
    again = aggregate.curve_interval(runs)
    assert all(np.array_equal(a, b) for a, b in zip(first, again))
    scores = {("cell", "uniform"): dict(enumerate(runs[:, 0]))}
    assert aggregate.per_env_intervals(scores) == aggregate.per_env_intervals(scores)
    matrices = {"x": runs[:, :1] / 2539, "y": runs[:, 1:] / 2539}
    assert aggregate.aggregates(matrices) == aggregate.aggregates(matrices)
    assert aggregate.aggregates(matrices)["y"] == aggregate.aggregates({"y": matrices["y"]})["y"]  # whoever is beside it
    assert aggregate.improvement(matrices, "x", "y") == aggregate.improvement(matrices, "x", "y")
    state = np.random.get_state()[1].copy()
    aggregate.curve_interval(runs)
    assert np.array_equal(np.random.get_state()[1], state)  # and the global generator is left as it was


def test_the_atari_report_gives_aggregates_intervals_for_the_same_runs(tmp_path):
    import argparse

    import atari100k

    rng = np.random.default_rng(0)
    games = ["RoadRunner", "KungFuMaster", "Frostbite"]  # not in sorted order, as the Atari sweeps name them
    (tmp_path / "records").mkdir()
    rows = []
    for game in games:
        for mode in ("per", "maper"):
            for seed in (1, 2, 3):
                score = float(rng.uniform(0, 20_000))
                (tmp_path / "records" / f"{game}__{mode}__{seed}.json").write_text(json.dumps(dict(
                    env_id=f"ALE/{game}-v5", mode=mode, seed=seed, returncode=0, curve=[[100_000, score]])))
                rows.append(dict(env_id=f"ALE/{game}-v5", mode=mode, seed=seed, gps=1.0))
    text = atari100k.summary(argparse.Namespace(games=games, modes=["per", "maper"], out=tmp_path), rows)
    scores = aggregate.load_scores(tmp_path)
    envs = sorted({env for env, _ in scores})
    expected, _ = aggregate.report(scores, envs, ["maper", "per"], aggregate.atari_reference(), "human-normalised")
    for mode in ("per", "maper"):
        line = next(x for x in expected.splitlines() if x.startswith(f"| {mode} | 3 | "))
        assert line in text.splitlines()


def test_the_priority_spread_of_a_buffer_by_hand():
    import priority_spread

    from common.buffer import ReplayBuffer

    buffer = ReplayBuffer(8, (1,), (1,), "cpu", prioritized=True, alpha=0.5, eps=0.5, seed=0)
    for _ in range(4):
        buffer.add(*(np.zeros((1, 1)),) * 2, np.zeros((1, 1)), np.zeros(1), np.zeros(1))
    buffer.update_priorities(np.arange(4), np.array([3.0, 1.0, 1.0, 1.0]))  # sigma 3 sets the largest so far
    buffer.update_priorities(np.array([0]), np.array([2.0]))  # ... and is sampled again, lower
    buffer.add(*(np.zeros((1, 1)),) * 2, np.zeros((1, 1)), np.zeros(1), np.zeros(1))  # stored at sigma 3
    s = priority_spread.spread(buffer.state_dict(), 0.5, 0.5)
    # p = sqrt(sigma + 0.5): the sampled four hold sqrt(2.5) and three sqrt(1.5), the new one sqrt(3.5)
    a, b = 2.5**0.5, 1.5**0.5
    assert (s["n"], s["new"]) == (5, 1) and s["new_over_median"] == pytest.approx(3.5**0.5 / b)
    assert s["new_mass"] == pytest.approx(3.5**0.5 / (3.5**0.5 + a + 3 * b))
    assert s["ess"] == pytest.approx((a + 3 * b) ** 2 / (2.5 + 3 * 1.5) / 4)
    assert s["top"] == pytest.approx(a / (a + 3 * b))  # the top 1% of four: one transition
    assert s["ess_squared"] == pytest.approx((4.5**0.5 + 3 * b) ** 2 / (4.5 + 3 * 1.5) / 4)  # sigma 4, 1, 1, 1
    c = 2**0.5 + 0.5  # sigma sqrt(2), 1, 1, 1
    assert s["ess_root"] == pytest.approx((c**0.5 + 3 * b) ** 2 / (c + 3 * 1.5) / 4)


def test_the_priority_spread_reads_a_runs_checkpoint_and_skips_uniform_replay(tmp_path):
    from helpers import SMOKE

    for replay in ("per", "uniform"):
        run_script("maper_td3.py", tmp_path, *SMOKE, "--replay", replay, "--model-heads", "none", "--run-name", replay,
                   "--save-model", "--save-buffer")
    paths = [str(tmp_path / "runs" / replay / "maper_td3.pt") for replay in ("per", "uniform")]
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "diagnostics" / "priority_spread.py"), *paths], capture_output=True,
                         text=True, check=True).stdout
    rows = [line.split(" | ") for line in out.splitlines()[2:]]
    assert len(rows) == 1 and rows[0][0] == f"| {tmp_path.name}/per" and rows[0][1:4] == ["600", "per", "600"]
    assert 0 < float(rows[0][5]) <= 1
    # a file that is no checkpoint, even after good ones: one clear line, and no table half-printed
    bad = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "diagnostics" / "priority_spread.py"), paths[0],
                          str(ROOT / "README.md")], capture_output=True, text=True)
    assert bad.returncode != 0 and bad.stdout == ""
    assert bad.stderr.strip().splitlines() == [f"priority_spread.py: {ROOT / 'README.md'} is not a checkpoint of "
                                               "maper_sac.py or maper_td3.py (UnpicklingError)"]


def test_the_mbpo_report_reads_each_modes_seeds_at_the_published_steps_and_says_whether_the_criterion_holds(tmp_path):
    import mbpo_hopper

    steps = range(10_000, 35_000, 5_000)

    def record(folder, script, mode, seed, values, forward=(0.0,) * 5, returncode=0, env_id="Hopper-v5", timing=None):
        (tmp_path / folder / "records").mkdir(parents=True, exist_ok=True)
        run = dict(env_id=env_id, mode=mode, seed=seed, returncode=returncode, wall_s=600.0, run_wall_s=1200.0,
                   curve=[[s, v] for s, v in zip(steps, values)], eval_lengths=[[s, 1000.0] for s in steps],
                   eval_forward=[[s, f] for s, f in zip(steps, forward)], timing=timing or {},
                   command=f"python /somewhere/{script} --seed {seed}")
        (tmp_path / folder / "records" / f"{env_id}__{mode}__{seed}.json").write_text(json.dumps(run))

    epochs = lambda *seconds: [[5000 + 1000 * i, s] for i, s in enumerate(seconds)]  # noqa: E731
    record("mbpo", "maper_mbpo.py", "uniform", 1, [100, 300, 500, 600, 700], forward=[0, 0, 1, 2, 3],
           timing={"time/model_training_s": epochs(0, 60, 120), "time/rollouts_s": epochs(0, 30, 30),
                   "time/sac_updates_s": epochs(0, 120, 240)})
    record("mbpo", "maper_mbpo.py", "uniform", 2, [100, 300, 600, 700, 800], forward=[0, 0, 2, 3, 4])
    record("mbpo", "maper_mbpo.py", "uniform", 3, [0] * 5, returncode=143)  # not finished: not counted
    record("mbpo", "maper_mbpo.py", "maper", 1, [100, 200, 300, 400, 500])
    record("sac", "maper_sac.py", "uniform", 1, [50, 100, 200, 300, 400])
    record("sac", "maper_sac.py", "uniform", 2, [50, 100, 200, 300, 400], env_id="Pendulum-v1")  # another env
    runs, short = mbpo_hopper.load(30_000, tmp_path / "mbpo", tmp_path / "sac")
    assert {label: sorted(seeds) for label, seeds in runs.items()} == {"MBPO": [1, 2], "MBPO + MaPER": [1], "SAC": [1]}
    assert short == []
    text = mbpo_hopper.report(runs, short, 30_000, tmp_path / "report.md")
    tables = text.split("\n\n")
    rows = lambda table: {tuple(c.strip() for c in line.split("|")[1:3]): [c.strip() for c in line.split("|")[3:-1]]  # noqa: E731
                          for line in table.splitlines() if line.startswith(("| M", "| S"))}
    returns, lengths, forward = rows(tables[1]), rows(tables[3]), rows(tables[5])
    # 10k-30k; the window 20k-30k's mean (500, 600, 700: 600); 1,200 s; the two training epochs' means by part
    assert returns[("MBPO", "1")] == ["100", "300", "500", "600", "700", "600", "20", "1.5", "0.5", "3.0", "5.0"]
    assert returns[("MBPO", "2")][5:7] == ["700", "20"] and returns[("MBPO", "2")][7:] == ["-"] * 4
    assert returns[("MBPO, mean ± std", "")] == ["100 ± 0", "300 ± 0", "550 ± 50", "650 ± 50", "750 ± 50"] + [""] * 6
    assert returns[("MBPO, published (Hopper-v2)", "")][:5] == ["360 ± 150", "480 ± 180", "550 ± 195", "610 ± 170",
                                                               "710 ± 150"]
    assert lengths[("SAC", "1")] == ["1,000"] * 5
    assert forward[("MBPO", "1")] == ["0.00", "0.00", "1.00", "2.00", "3.00"]
    assert forward[("MBPO, mean ± std", "")][2:] == ["1.50 ± 0.50", "2.50 ± 0.50", "3.50 ± 0.50"]
    # MBPO's window: (600 + 700) / 2 = 650 >= 550, above SAC's (200 + 300 + 400) / 3 = 300; forward (2 + 3) / 2
    assert "criterion (over the 3 evaluations 20k-30k that every run has): MBPO's mean evaluation return 650 (2 seeds) " \
           "is at or above 550" in text
    assert "- and above our SAC's 300 (1 seed)" in text and "forward distance there: 2.50 m, at least 0.5 m" in text
    assert "criterion MET on 2 of the protocol's 3 seeds: not yet the check's verdict" in text
    # Figure 3's comparison over the same window: MaPER's (300 + 400 + 500) / 3 = 400 below both plain seeds' 600, 700
    assert "Figure 3 (MBPO + MaPER against MBPO), the mean evaluation return over the same 3 evaluations: MBPO + MaPER " \
           "400 ± 0 (1 seed), MBPO 650 ± 50 (2 seeds); P(MBPO + MaPER > MBPO) = 0.00 [0.00, 0.00] (rliable, 95% " \
           "stratified bootstrap over seeds); not yet the check's comparison: MBPO + MaPER has 1 of the protocol's 3 " \
           "seeds and MBPO has 2 of the protocol's 3 seeds" in text
    assert (tmp_path / "report.png").exists() and "![Hopper-v5](report.png)" in text
    # a third seed that scores by standing still: the mean return still passes, the forward distance does not
    record("mbpo", "maper_mbpo.py", "uniform", 3, [1000] * 5, forward=[0.01] * 5)
    record("mbpo", "maper_mbpo.py", "uniform", 4, [900] * 4)  # finished short of the budget: named, not counted
    runs, short = mbpo_hopper.load(30_000, tmp_path / "mbpo", tmp_path / "sac")
    assert short == [f"MBPO seed 4 ({tmp_path / 'mbpo' / 'records' / 'Hopper-v5__uniform__4.json'})"]
    text = mbpo_hopper.report(runs, short, 30_000, tmp_path / "report.md")
    assert "return 767 (3 seeds) is at or above 550" in text  # (600 + 700 + 1000) / 3
    assert "forward distance there: 1.67 m" in text  # (2 + 3 + 0.01) / 3
    assert "criterion MET\n" in text and "stopped short: MBPO seed 4" in text  # three seeds: the verdict
    assert "MBPO 767 ± 170 (3 seeds); P(MBPO + MaPER > MBPO) = 0.00" in text  # std of 600, 700, 1000 (ddof 0)
    assert "check's comparison: MBPO + MaPER has 1 of the protocol's 3 seeds\n" in text
    assert mbpo_hopper.against_plain({"MBPO": runs["MBPO"]}, 30_000) == [
        "Figure 3 (MBPO + MaPER against MBPO): not both modes have a finished run at this budget yet"]
    record("mbpo", "maper_mbpo.py", "uniform", 1, [1000] * 5, forward=[0.0] * 5)
    record("mbpo", "maper_mbpo.py", "uniform", 2, [1000] * 5, forward=[0.1] * 5)
    text = mbpo_hopper.report(*mbpo_hopper.load(30_000, tmp_path / "mbpo", tmp_path / "sac"), 30_000, tmp_path / "r.md")
    assert "forward distance there: 0.04 m, BELOW 0.5 m" in text and "criterion NOT MET" in text
    # at a budget of 25k the window is 20k-25k
    text = mbpo_hopper.report(*mbpo_hopper.load(25_000, tmp_path / "mbpo", tmp_path / "sac"), 25_000, tmp_path / "r.md")
    assert "over the 2 evaluations 20k-25k" in text and "our SAC's 250" in text
    record("sac", "maper_mbpo.py", "uniform", 1, [0] * 5)  # the same run in two folders: refused
    with pytest.raises(SystemExit, match="MBPO seed 1 has two records"):
        mbpo_hopper.load(30_000, tmp_path / "mbpo", tmp_path / "sac")


def test_mbpo_epoch_time_reads_the_records_timing_and_says_in_one_line_when_there_is_none(tmp_path):
    (tmp_path / "records").mkdir()
    timing = {"time/model_training_s": [[5000, 0.0], [6000, 60.0]], "time/rollouts_s": [[5000, 0.0], [6000, 5.5]],
              "time/sac_updates_s": [[5000, 0.0], [6000, 200.0]], "charts/gradient_steps_per_second": [[6000, 100.0]]}
    (tmp_path / "records" / "Hopper-v5__uniform__1.json").write_text(json.dumps(dict(timing=timing)))
    script = [sys.executable, str(ROOT / "benchmarks" / "reports" / "mbpo_epoch_time.py"), "--results", str(tmp_path)]
    done = subprocess.run(script, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    # the random-steps epoch (no SAC updates) left out; the total 60 + 5.5 + 200
    assert done.stdout.splitlines()[-1] == "| Hopper-v5__uniform__1 | 5 (6000) | 60.0 | 5.5 | 200.0 | 265.5 | 100.0 |"
    assert len(done.stdout.splitlines()) == 5
    (tmp_path / "records" / "Hopper-v5__uniform__1.json").write_text(json.dumps(dict(curve=[])))  # a record before timing
    done = subprocess.run(script, capture_output=True, text=True)
    assert done.returncode == 1 and done.stdout == ""
    assert done.stderr.strip().splitlines() == [f"mbpo_epoch_time.py: error: {tmp_path} has no MBPO run's time/* series: "
                                               "neither records/ whose records keep `timing` (run.py writes it since the "
                                               "Hopper 30k check) nor runs/ with TensorBoard logs"]


def test_late_lows_counts_the_late_low_evaluations_and_the_chance_of_their_split(tmp_path):
    import late_lows

    for folder, mode, seed, curve in [("a", "sb3", 1, [[80, 10.0], [90, 900.0], [100, 950.0]]),
                                      ("a", "sb3", 2, [[80, 900.0], [90, 900.0], [100, 900.0]]),
                                      ("b", "uniform", 1, [[80, 900.0], [90, 700.0], [100, 100.0]]),
                                      ("b", "uniform", 2, [[80, 900.0], [90, 500.0], [100, 900.0]])]:
        records = tmp_path / folder / "td3_hopper" / "records"
        records.mkdir(parents=True, exist_ok=True)
        (records / f"E__{mode}__{seed}.json").write_text(json.dumps(dict(env_id="E", mode=mode, seed=seed, returncode=0,
                                                                            curve=curve, command="maper_td3.py")))
    cell, _, title = late_lows.load_cell(tmp_path / "a" / "td3_hopper", tmp_path / "b" / "td3_hopper")
    text = late_lows.report(cell, title, from_step=90, below=800, pairs=[("uniform", "sb3")])
    # sb3's low (10) is before step 90; uniform's three lows are in both its runs, one of them its final
    # the late evaluations' mean per run: sb3 (950 + 900) / 2 = 925 and 900, so 912.5 ± 12.5; uniform 400 and 700
    assert "| sb3 | 2 | 4 | 912 ± 12 | 0 | 0 | 0 | none |" in text
    assert "| uniform | 2 | 4 | 550 ± 150 | 3 | 2 | 1 | 700 (1, 0k), 100 (1, 0k), 500 (2, 0k) |" in text
    # by runs: 4 runs, 2 low, both in uniform's 2: 1 / C(4, 2) = 1/6; by evaluations: 8, 3 low, all 3 in
    # uniform's 4: C(4, 3) / C(8, 3) = 4/56
    assert "= 0.167 by runs, 0.071 by evaluations" in text
    # each late step's mean over the runs: at 100, sb3 (950 + 900) / 2, uniform (100 + 900) / 2
    assert "| 100 | 925 (0/2) | 500 (0/2) |" in text
    assert late_lows.upper_tail(10, 5, 5, 4) == pytest.approx(26 / 252)  # the base check's 4 of 5 runs against 1 of 5



def test_figure1_reads_the_papers_statements_seed_against_seed():
    import figure1

    def run(td, gap):  # TD errors at steps 100..400; Q - G at 100 and 400 (Q = 10 + gap, G = 10)
        steps = np.array([100, 200, 300, 400])
        return {"losses/td_error": (steps, np.array(td)), "eval/q_estimate": (steps[[0, 3]], np.array([10.0 + gap] * 2)),
                "eval/discounted_return": (steps[[0, 3]], np.array([10.0, 10.0]))}

    # MaPER: TD halves at 300 (peak 4 at 200, 1.5 at 300) and never (3 stays above 2); its TD at 100 is 1 and 3;
    # Q - G at 100 is +1 and -3. Uniform: halves at 400 and at 200; TD at 100 is 4 and 2; Q - G +2 and -0.5
    runs = {"uniform": {1: run([4, 4, 3, 1], 2.0), 2: run([2, 0.5, 0.5, 0.5], -0.5)},
            "maper": {1: run([1, 4, 1.5, 1], 1.0), 2: run([3, 4, 3, 3], -3.0)}}
    rows = figure1.statements(runs, width=1, at=[100, 400], warmup=0)
    assert rows[3] == "| statement (MaPER's) | against uniform |"
    # sooner: 300 < 400 only of the four pairs (never is later than any) -> 0.25; lower TD at 100: 1 < 4, 1 < 2,
    # 3 < 4 -> 0.75; nearer at 100: |1| < |2| only -> 0.25 (0.75 if the sign were not dropped)
    assert rows[5].startswith("| its TD error halves sooner | 0.25 [") and len(rows) == 8
    assert rows[6].startswith("| its TD error is lower at 100 | 0.75 [")
    assert rows[7].startswith("| its Q estimate is nearer the return at 100 (smaller abs(Q - G)) | 0.25 [")
    assert figure1.statements({"uniform": runs["uniform"]}, 1, [100, 400], 0) == []  # no MaPER: no statements


def toy_record(env_id: str, mode: str, seed: int, script: str) -> dict:
    """A finished run's record with a curve, gaits and learning signals: what the report builders read."""
    steps = [50, 100, 150]
    return dict(env_id=env_id, mode=mode, seed=seed, returncode=0, command=f"python {script} --seed {seed}",
                curve=[[s, 10.0 * seed + s / 10] for s in steps], eval_lengths=[[s, 20.0 + s] for s in steps],
                eval_forward=[[s, s / 100] for s in steps],
                learning={"losses/td_error": [[s, 100.0 / s] for s in range(10, 160, 10)],
                          "eval/q_estimate": [[s, 5.0] for s in steps], "eval/discounted_return": [[s, 4.0] for s in steps]})


def test_the_report_scripts_run_from_any_folder_and_write_their_reports(tmp_path):
    # the shell builders cd to the repository's root themselves (a move into reports/ once left them one level short)
    out = tmp_path / "sac_humanoid150k"
    (out / "records").mkdir(parents=True)
    for mode in ("uniform", "per", "maper"):
        for seed in (1, 2):
            record = toy_record("HumanoidBulletEnv-v0", mode, seed, "maper_sac.py")
            (out / "records" / f"HumanoidBulletEnv-v0__{mode}__{seed}.json").write_text(json.dumps(record))
    env = dict(os.environ, PYTHON=sys.executable, OUT=str(out))
    done = subprocess.run(["bash", str(ROOT / "benchmarks" / "reports" / "humanoid.sh")], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "(" + str(out / "records") + ": uniform per maper)" in done.stdout  # maper-flat has no records yet
    # seed 1's mean evaluation return 20, seed 2's 30 in every mode: raw returns, not rescaled
    assert "| HumanoidBulletEnv-v0 | maper | 2 | 25.0 [20.0, 30.0] | 25.000 |" in (out / "aggregate_mean.md").read_text()
    assert "P(maper > uniform) = 0.500" in (out / "aggregate_final.md").read_text()
    assert "| uniform | 2 | 170 ± 0 | 170 (1), 170 (2) | 120 ± 0 | 1.50 ± 0.00 | 1.00 ± 0.00 |" in (out / "cells.md").read_text()
    figure = (out / "figure1.md").read_text().splitlines()  # uniform, per, maper; Q - G = 5 - 4; final: 25 and 35
    assert figure[4].startswith("| maper | 2 | ") and figure[4].endswith(" | +1.0 | +1.0 | +1.0 | 30.0 |")
    cc = tmp_path / "cc150k"
    for cell, script, env_id in (("td3_hopper", "maper_td3.py", "HopperBulletEnv-v0"),
                                 ("td3_halfcheetah", "maper_td3.py", "HalfCheetahBulletEnv-v0"),
                                 ("sac_hopper", "maper_sac.py", "HopperBulletEnv-v0")):
        (cc / cell / "records").mkdir(parents=True)
        for mode in ("uniform", "maper"):
            (cc / cell / "records" / f"{env_id}__{mode}__1.json").write_text(json.dumps(toy_record(env_id, mode, 1, script)))
    (cc / "reference.json").write_text(json.dumps({cell: [0.0, 100.0] for cell in ("td3_hopper", "td3_halfcheetah", "sac_hopper")}))
    done = subprocess.run(["bash", str(ROOT / "benchmarks" / "reports" / "continuous_control_report.sh")], cwd=tmp_path,
                          env=dict(env, OUT=str(cc)), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert all((cc / name).exists() for name in ("cells.md", "aggregate_final.md", "td3_hopper/figure1.md"))

@pytest.mark.parametrize("tool, flags", [("common_share.py", ["--repeats", "2"]),
                                         ("gradient_step.py", ["--script", "maper_sac.py", "--rounds", "1", "--steps", "1"])])
def test_the_step_timers_take_a_buffer_of_fewer_than_10000_transitions_and_refuse_one_smaller_than_a_batch(tool, flags):
    path = str(ROOT / "benchmarks" / "diagnostics" / tool)
    done = subprocess.run([sys.executable, path, *flags, "--stored", "5000"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert ("stored of 1e6" if tool == "common_share.py" else "ms per gradient step") in done.stdout
    refused = subprocess.run([sys.executable, path, *flags, "--stored", "100"], capture_output=True, text=True, timeout=300)
    assert refused.returncode == 2 and "Traceback" not in refused.stderr
    assert refused.stderr.strip().splitlines()[-1].endswith(
        "--stored must be from --batch-size (256) to the buffer's 1,000,000, got 100")


def test_cells_refuses_an_out_in_a_folder_that_does_not_exist(tmp_path):
    (tmp_path / "cell" / "records").mkdir(parents=True)
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "cells.py"), "--cells", str(tmp_path / "cell"),
                           "--out", str(tmp_path / "missing" / "cells.md")], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines()[-1].endswith(f"--out {tmp_path}/missing/cells.md: the folder "
                                                         f"{tmp_path}/missing does not exist")


def test_a_record_keeps_mbpos_epoch_times_whole_and_nothing_for_a_script_without_them():
    import run

    gps = [(6000, 40.0), (7000, 37.5)]
    mbpo = {"time/sac_updates_s": [(5000, 0.0), (6000, 500.0), (7000, 533.3)], "time/rollouts_s": [(6000, 5.0)],
            "charts/gradient_steps_per_second": gps, "losses/qf_loss": [(6000, 1.0)]}
    assert run.timing(mbpo) == {"charts/gradient_steps_per_second": gps, "time/rollouts_s": [(6000, 5.0)],
                                "time/sac_updates_s": [(5000, 0.0), (6000, 500.0), (7000, 533.3)]}
    assert run.timing({"charts/gradient_steps_per_second": gps, "losses/qf_loss": [(6000, 1.0)]}) == {}  # SAC's


def test_plumbing_share_classifies_each_statement_by_its_rule():
    import plumbing_share

    text = '''if __name__ == "__main__":
    import signal
import numpy as np


class Args:
    """flags"""
    seed: int = 1
    """the seed"""


def update(x, writer):
    """one step"""
    y = x * 2  # algorithm
    writer.add_scalar("y", y, 0)
    return y


if __name__ == "__main__":
    args = Args()
    for step in range(3):
        y = update(step, None)
        env.step(y)
        print(y)
'''
    m = plumbing_share.measure(text)
    kinds = {n: k[0] for n, k in m["kinds"].items()}
    # the guard and the import, Args' two lines, update's def/y/writer/return, then main's lines
    assert kinds == {1: "p", 2: "p", 3: "p", 6: "p", 8: "p", 12: "a", 14: "a", 15: "p", 16: "a", 19: "a", 20: "a",
                     21: "a", 22: "a", 23: "a", 24: "p"}
    assert m["code"] == 15 and m["plumbing"] == pytest.approx(7 / 15) and m["first_step"] == 4
