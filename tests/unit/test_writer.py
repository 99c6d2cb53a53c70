"""Temporaries are removed only when their owner is provably gone (the service's workers share a data
directory across processes, pid namespaces and hosts)."""

import os
import subprocess

from owrt.writer import TEMPORARY, _host_and_namespace, owner_tag, staging_directory
from service.housekeeping import remove_stale_temporaries


def test_only_temporaries_of_provably_gone_owners_are_removed(tmp_path):
    here = _host_and_namespace()
    host, namespace = here.split(".")
    finished = subprocess.Popen(["true"])
    finished.wait()
    live = tmp_path / f"{TEMPORARY}{owner_tag()}-live"
    live.mkdir()
    inside_live = live / f"{TEMPORARY}{here}.{finished.pid}.1-nested"  # never looked at: its parent is live
    inside_live.write_text("x")
    dead = tmp_path / "scene" / f"{TEMPORARY}{here}.{finished.pid}.1-dead.zip"
    dead.parent.mkdir()
    dead.write_text("x")
    reused = tmp_path / f"{TEMPORARY}{here}.{os.getpid()}.1-reused"  # our pid, another start time
    reused.mkdir()
    other_namespace = tmp_path / f"{TEMPORARY}{host}.{int(namespace) + 1}.{finished.pid}.1-other"
    other_host = tmp_path / f"{TEMPORARY}00000000.{namespace}.{finished.pid}.1-other"
    for path in (other_namespace, other_host):
        path.write_text("x")
    not_ours = tmp_path / ".tmp-garbage"
    not_ours.write_text("x")
    with staging_directory(tmp_path / "scene"):  # the library cleans up after no one: the workers' chores do
        assert dead.exists()
    assert remove_stale_temporaries(tmp_path) == 2
    assert not dead.exists() and not reused.exists()
    assert all(p.exists() for p in (live, inside_live, other_namespace, other_host, not_ours))
