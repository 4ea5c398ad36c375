"""How many cores this process may use: its CPU affinity, capped by its cgroup's CPU quota.

`os.cpu_count()` is the host's count. A container limited with `--cpus 2` (a cgroup quota) or a
process pinned with `taskset -c 0,1` (its affinity) sees every core of the host there, and one
server process per core of the host would then share two cores, each with its own memory. So the
default of `processes` (app/settings.py) counts what the kernel lets this process run on:

- its affinity mask (`os.sched_getaffinity(0)`),
- cgroup v2: the smallest `cpu.max` quota from its own cgroup up to the root (a parent's limit
  binds its children too), as a number of cores, rounded up (1.5 cores: 2 processes may use all
  of it; the kernel throttles the excess, rounding down would leave half a core idle),
- cgroup v1: `cpu.cfs_quota_us / cpu.cfs_period_us` of its cpu controller's cgroup, the same way.

Whichever is smaller, at least 1. Every read failure means "no limit from this source": a missing
or unreadable file must never stop the service from starting.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

CGROUP_ROOT = Path("/sys/fs/cgroup")
PROC_SELF_CGROUP = Path("/proc/self/cgroup")


def usable_cores(cgroup_root: Path = CGROUP_ROOT, proc_self_cgroup: Path = PROC_SELF_CGROUP) -> int:
    """Cores this process may use: min(affinity, cgroup quota rounded up), at least 1."""
    counts = [affinity_cores()]
    quota = cgroup_quota_cores(cgroup_root, proc_self_cgroup)
    if quota is not None:
        counts.append(math.ceil(quota - 1e-9))  # 2.0000001 from float division is still 2
    return max(1, min(counts))


def affinity_cores() -> int:
    """Cores in this process's affinity mask (os.cpu_count() where there is no such call)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def cgroup_quota_cores(cgroup_root: Path = CGROUP_ROOT, proc_self_cgroup: Path = PROC_SELF_CGROUP) -> float | None:
    """The CPU quota of this process's cgroup in cores (e.g. 1.5), None if there is none."""
    memberships = _memberships(proc_self_cgroup)
    v2 = _v2_quota(cgroup_root, memberships.get("", "/"))
    if v2 is not None:
        return v2
    for controllers, path in memberships.items():
        if "cpu" in controllers.split(","):
            return _v1_quota(cgroup_root, controllers, path)
    return _v1_quota(cgroup_root, "cpu", "/")


def _memberships(proc_self_cgroup: Path) -> dict[str, str]:
    """{controllers: cgroup path} from /proc/self/cgroup ("0::/a/b" is v2, controllers "")."""
    out: dict[str, str] = {}
    try:
        text = proc_self_cgroup.read_text()
    except OSError:
        return out
    for line in text.splitlines():
        parts = line.split(":", 2)
        if len(parts) == 3:
            out[parts[1]] = parts[2]
    return out


def _read(path: Path) -> str | None:
    try:
        return path.read_text().strip()
    except OSError:
        return None


def _levels(base: Path, cgroup_path: str) -> list[Path]:
    """base/a/b, base/a, base for cgroup path /a/b: the cgroup and its ancestors, innermost first.

    Inside a container's cgroup namespace the path is "/" and base itself is the container's."""
    parts = [p for p in cgroup_path.strip().split("/") if p and p != ".."]
    return [base.joinpath(*parts[:k]) for k in range(len(parts), -1, -1)]


def _v2_quota(cgroup_root: Path, cgroup_path: str) -> float | None:
    """Smallest `cpu.max` quota ("QUOTA PERIOD" or "max PERIOD") along the cgroup's ancestry."""
    quotas = []
    for level in _levels(cgroup_root, cgroup_path):
        fields = (_read(level / "cpu.max") or "").split()
        if len(fields) == 2 and fields[0] != "max":
            try:
                quota, period = int(fields[0]), int(fields[1])
            except ValueError:
                continue
            if quota > 0 and period > 0:
                quotas.append(quota / period)
    return min(quotas) if quotas else None


def _v1_quota(cgroup_root: Path, controllers: str, cgroup_path: str) -> float | None:
    """cfs_quota_us / cfs_period_us of the cpu controller's cgroup (-1: no quota), innermost set
    level first; the controller is mounted as cpu, cpu,cpuacct or cpuacct,cpu."""
    mounts = [cgroup_root / name for name in dict.fromkeys((controllers, "cpu", "cpu,cpuacct", "cpuacct,cpu"))]
    quotas = []
    for mount in mounts:
        if not mount.is_dir():
            continue
        for level in _levels(mount, cgroup_path):
            try:
                quota = int(_read(level / "cpu.cfs_quota_us") or "-1")
                period = int(_read(level / "cpu.cfs_period_us") or "0")
            except ValueError:
                continue
            if quota > 0 and period > 0:
                quotas.append(quota / period)
        break  # one mount of the controller is enough; the others are its aliases
    return min(quotas) if quotas else None
