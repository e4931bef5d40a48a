"""What `demcal calibrate` checks before it logs, creates or runs anything.

``prepare_study(study_dir, dask=...)`` validates the ``--dask`` address, creates and probes the study
folder, takes the folder's lock (refusing, with the holder's PID and host, when another process
writes it) and checks the store (damage is refused here, not after a stage of runs). It returns the
held lock; the caller releases it when the study (and its report) is done.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from demcal.errors import DemcalError, prepare_output_dir
from demcal.study import lock as study_lock
from demcal.study.store import check_store

# Schemes a remote Dask scheduler listens on (distributed.comm's network backends).
DASK_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")
_HOST = re.compile(r"[A-Za-z0-9._-]+|\[[0-9A-Fa-f:.]+\]")


def check_dask_address(address: Any) -> Any:
    """``address`` if it looks like a Dask scheduler address (``[SCHEME://]HOST:PORT``); a Client passes through."""
    if address is None or not isinstance(address, str):
        return address
    example = "give the scheduler's address, e.g. tcp://HOST:8786 (what `dask scheduler` prints)"
    text = address.strip()
    scheme, sep, location = text.partition("://")
    if not sep:
        scheme, location = "tcp", text
    if scheme not in DASK_SCHEMES:
        raise DemcalError(f"{address!r}: unknown scheme '{scheme}://'; use one of "
                          f"{', '.join(s + '://' for s in DASK_SCHEMES)}; {example}", field="--dask")
    host, colon, port = location.rpartition(":")
    if not colon or not host:
        raise DemcalError(f"{address!r} is not HOST:PORT; {example}", field="--dask")
    if not _HOST.fullmatch(host):
        raise DemcalError(f"{address!r}: '{host}' is not a host name or IP address; {example}", field="--dask")
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise DemcalError(f"{address!r}: port '{port}' is not a number from 1 to 65535; {example}", field="--dask")
    return text


def prepare_study(study_dir: str | Path, *, dask: Any = None, field: str = "--dir",
                  study_name: str | None = None) -> study_lock.StudyLock:
    """Check everything a study run needs before its first line of output; return the held lock.

    With ``study_name``, a folder that already holds another study (its stored ``study.name``
    differs) is refused: resuming it with this config would overwrite that study's result, report
    and exports. A changed config of the same study (more runs, another margin) resumes as before."""
    check_dask_address(dask)
    directory = prepare_output_dir(study_dir, field=field)
    held = study_lock.acquire(directory, field=field)
    try:
        if check_store(directory) and study_name is not None:
            _check_same_study(directory, study_name, field)
    except BaseException:
        held.release()
        raise
    return held


def _check_same_study(directory: Path, study_name: str, field: str) -> None:
    from demcal.study.store import StudyStore

    with StudyStore(directory, read_only=True) as store:
        stored = (store.meta("config") or {}).get("study", {}).get("name")
    if stored is not None and stored != study_name:
        raise DemcalError(f"{directory} holds the study '{stored}', not '{study_name}': running this config there "
                          f"would overwrite its result, report and exports; give another --dir (the default is "
                          f"study-{study_name}), or set study.name = '{stored}' to resume that study", field=field)
