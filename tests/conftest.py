import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/toys.py

# The longest test files first (measured: `--durations=0`, summed per file), the others after them in their
# order: with `-n auto --dist loadfile` each worker takes whole files as it frees up, so the short files fill
# the end of the run instead of one worker finishing a long file alone.
LONGEST_FIRST = ("test_store.py", "test_memcheck.py", "test_stationarity.py", "test_reliability.py", "test_report.py",
                 "test_dask_faults.py", "test_faults.py", "test_run.py", "test_examples.py", "test_export.py",
                 "test_surrogate_solver.py", "test_extending.py", "test_sca.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(Path(str(item.fspath)).name, len(rank)))  # stable: in-file order kept
