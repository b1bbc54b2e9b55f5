import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]  # on the import path, with benchmarks/, by pytest.ini

# Under pytest-xdist (`-n auto`, the README's command) the workers share the machine's cores: each gets its
# share of torch threads, as do the scripts it starts (they inherit the variable; benchmarks/run.py sets its
# runs' own), or the workers' OpenMP threads outnumber the cores and spin against each other. An OMP_NUM_THREADS
# given on the command line caps the share (`-n 1` beside a training run: OMP_NUM_THREADS=1 keeps it to one core).
if "PYTEST_XDIST_WORKER_COUNT" in os.environ:
    threads = max(1, (os.cpu_count() or 1) // int(os.environ["PYTEST_XDIST_WORKER_COUNT"]))
    if os.environ.get("OMP_NUM_THREADS", "").isdigit() and int(os.environ["OMP_NUM_THREADS"]) >= 1:
        threads = min(threads, int(os.environ["OMP_NUM_THREADS"]))
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(threads)
    import torch

    torch.set_num_threads(threads)
