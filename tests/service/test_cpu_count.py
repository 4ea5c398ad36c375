"""The default process count: cores of the affinity mask, capped by a cgroup v2 or v1 CPU quota."""

from __future__ import annotations

import pytest

from app import cpus
from app.settings import Settings


@pytest.fixture
def affinity(monkeypatch):
    """affinity(n): this process may run on n cores, as far as app.cpus can tell."""

    def set_cores(n: int) -> None:
        monkeypatch.setattr(cpus.os, "sched_getaffinity", lambda pid: set(range(n)))

    set_cores(8)
    return set_cores


def write(path, text: str):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def v2_host(tmp_path, cgroup_path: str, limits: dict[str, str]):
    """A fake /sys/fs/cgroup (v2) and /proc/self/cgroup: cpu.max per cgroup directory."""
    root = tmp_path / "cgroup"
    root.mkdir()
    for directory, cpu_max in limits.items():
        write(root / directory / "cpu.max", cpu_max + "\n")
    return root, write(tmp_path / "proc_self_cgroup", f"0::{cgroup_path}\n")


@pytest.mark.parametrize(
    ("cgroup_path", "limits", "cores"),
    [
        ("/", {".": "max 100000"}, 8),  # no quota: the affinity counts
        ("/", {".": "200000 100000"}, 2),  # --cpus 2 in a container's own namespace
        ("/", {".": "150000 100000"}, 2),  # 1.5 cores: rounded up
        ("/", {".": "50000 100000"}, 1),  # half a core: still one process
        ("/", {".": "1600000 100000"}, 8),  # a quota above the affinity: the affinity counts
        ("/kubepods/pod1/c1", {"kubepods/pod1/c1": "max 100000", "kubepods/pod1": "300000 100000"}, 3),  # parent's
        ("/a/b", {"a/b": "400000 100000", "a": "200000 100000"}, 2),  # the smallest along the way
        ("/a/b", {}, 8),  # no cpu controller enabled anywhere
    ],
)
def test_cgroup_v2_quota_caps_the_affinity(tmp_path, affinity, cgroup_path, limits, cores):
    root, proc = v2_host(tmp_path, cgroup_path, limits)
    assert cpus.usable_cores(root, proc) == cores


@pytest.mark.parametrize(
    ("mount", "quota", "period", "cores"),
    [
        ("cpu", "-1", "100000", 8),  # v1 without a quota (this development machine)
        ("cpu", "300000", "100000", 3),
        ("cpu,cpuacct", "250000", "100000", 3),
        ("cpu", "not a number", "100000", 8),  # unreadable: no limit, never a crash
    ],
)
def test_cgroup_v1_cfs_quota_caps_the_affinity(tmp_path, affinity, mount, quota, period, cores):
    root = tmp_path / "cgroup"
    write(root / mount / "cpu.cfs_quota_us", quota)
    write(root / mount / "cpu.cfs_period_us", period)
    proc = write(tmp_path / "proc_self_cgroup", f"4:memory:/x\n2:{mount}:/\n0::/\n")
    assert cpus.usable_cores(root, proc) == cores


def test_v1_inside_a_container_reads_its_own_cgroup_at_the_mount(tmp_path, affinity):
    # Without a cgroup namespace the path names the host's hierarchy, absent inside the container;
    # the mount point itself is the container's cgroup.
    root = tmp_path / "cgroup"
    write(root / "cpu" / "cpu.cfs_quota_us", "200000")
    write(root / "cpu" / "cpu.cfs_period_us", "100000")
    proc = write(tmp_path / "proc_self_cgroup", "2:cpu:/docker/0123abcd\n")
    assert cpus.usable_cores(root, proc) == 2


def test_the_affinity_counts_not_the_hosts_cores(tmp_path, affinity, monkeypatch):
    affinity(2)
    monkeypatch.setattr(cpus.os, "cpu_count", lambda: 64)
    assert cpus.usable_cores(tmp_path / "none", tmp_path / "none") == 2


def test_missing_files_mean_no_limit(tmp_path, affinity):
    assert cpus.usable_cores(tmp_path / "no-cgroup-fs", tmp_path / "no-proc") == 8
    assert cpus.cgroup_quota_cores(tmp_path / "no-cgroup-fs", tmp_path / "no-proc") is None


def test_the_processes_setting_defaults_to_the_usable_cores(monkeypatch):
    monkeypatch.setattr("app.settings.usable_cores", lambda: 3)
    monkeypatch.delenv("TRAJPRED_PROCESSES", raising=False)
    assert Settings().processes == 3
    monkeypatch.setenv("TRAJPRED_PROCESSES", "1")
    assert Settings().processes == 1


def test_a_host_of_more_cores_than_processes_allowed_still_starts(monkeypatch):
    from app.settings import MAX_PROCESSES

    monkeypatch.setattr("app.settings.usable_cores", lambda: 96)
    monkeypatch.delenv("TRAJPRED_PROCESSES", raising=False)
    assert Settings().processes == MAX_PROCESSES
