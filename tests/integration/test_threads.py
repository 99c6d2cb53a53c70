"""Solver threads are the process's choice: set once, never changed by a solve, so solves in several
threads of one process all run with it."""

import faulthandler
import threading
import traceback

import numpy as np
import pytest

from owrt import radio, radiomap, rt
from owrt.errors import InvalidSpecError

TX = {"latitude": 43.7365, "longitude": 7.4200, "height_agl": 20.0}
SOLVE = {"frequency_hz": 3.5e9, "cell_size_m": 10.0, "samples_per_tx": 100_000, "max_depth": 2, "diffraction": False}


@pytest.fixture
def two_threads():
    configured = rt.set_threads(2)
    yield configured
    rt.set_threads(None)


def test_two_maps_at_once_in_two_threads_leave_the_thread_count_as_configured(monaco_bounded_dir, two_threads):
    import drjit as dr

    maps, failures = {}, []

    def solve(seed: int) -> None:
        try:
            scene, radio_map = radio.solve(radio.make_request([TX], seed=seed, **SOLVE), monaco_bounded_dir)
            maps[seed] = radiomap.raster(scene, radio_map)
        except Exception:  # noqa: BLE001 - reported below, with the thread's traceback
            failures.append(traceback.format_exc())

    workers = [threading.Thread(target=solve, args=(seed,)) for seed in (1, 2)]
    faulthandler.dump_traceback_later(300, exit=True)  # CI once hung here: every thread's stack, then exit
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join()
    faulthandler.cancel_dump_traceback_later()
    assert failures == [], "\n".join(failures)  # CI once saw "jit_var_gather(): ... from an empty array!" here
    assert dr.thread_count() == two_threads == 2
    assert all(m.tags["solver_threads"] == 2 for m in maps.values())
    serial = radiomap.raster(*radio.solve(radio.make_request([TX], seed=1, **SOLVE), monaco_bounded_dir))
    both = np.isfinite(serial.values_db[0]) & np.isfinite(maps[1].values_db[0])
    assert both.mean() > 0.3  # real maps
    # the same seed alone and beside another solve: the same rays, summed in another order (no diffraction):
    # float32 sums, identical in nearly every cell (a CI run had one cell of 967 0.0034 dB apart)
    difference = np.abs(maps[1].values_db[0][both] - serial.values_db[0][both])
    assert np.median(difference) <= 1e-4 and difference.max() <= 0.05, difference.max()


def test_threads_must_be_a_whole_number():
    with pytest.raises(InvalidSpecError, match="threads"):
        rt.set_threads(0)
