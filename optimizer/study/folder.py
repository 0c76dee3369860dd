"""A study's output folder: its lock, and its results.json read, checked and written.

    with StudyLock(out, "loader", log):            # one study at a time in a folder
        old = read_results(out / "results.json")     # {} when there is none
        kept = kept_stages(old, spec, run_hash, out / "results.json", log)
        write_results(out / "results.json", results)

The lock is an ``fcntl.flock`` on ``OUTPUT_DIR/.study.lock``: the kernel
releases it when its process ends, however it ends (``kill -9`` too), so a
lock left behind is recognised without guessing from a pid whether its
owner is alive (a pid can be reused, and means nothing on another host).
The file names its holder (study, pid, host, start time) for the message
that refuses a second study.

Every entry written carries ``entry_sha256``, a digest of its content and of
the run's hash: `kept_stages` keeps an entry only when it belongs to the same
study, FMU and run options and is unchanged since it was written.
"""
from __future__ import annotations

import contextlib
import datetime
import errno
import hashlib
import json
import os
import socket
from pathlib import Path

from ..errors import OptimizerError

try:
    import fcntl
except ImportError:                 # not a POSIX system: no lock (said in the log)
    fcntl = None

__all__ = ["StudyLock", "LOCK_NAME", "DIGEST_KEY", "read_results", "write_results",
           "write_text", "writing", "entry_digest", "kept_stages"]

LOCK_NAME = ".study.lock"          # in the output folder, while a study writes it
DIGEST_KEY = "entry_sha256"        # in every results.json entry: its content's digest

# what a stage's entry must hold besides "design" and "cost" for the later stages and the tables
REQUIRED_FIELDS = {"topt": ("tolerances", "bands"), "pareto": ("points",),
                   "sampling": ("points",)}


def _holder_text(info):
    if not info:
        return "a study (its details not written yet)"
    return (f"study {info.get('study')!r} (pid {info.get('pid')} on {info.get('host')}, "
            f"started {info.get('started')})")


class StudyLock:
    """The lock of a study folder: one study writes a folder at a time.

    Parameters
    ----------
    folder : str or pathlib.Path
        The output folder (it exists).
    study : str
        The study's name, written into the lock for the message of a refused one.
    log : callable
        ``log(line)`` gets the line that says a stale lock was taken over.

    Raises
    ------
    codesign.optimizer.errors.OptimizerError
        From `acquire`, when another process holds the folder's lock (the
        message names its study, pid, host and start time).

    Examples
    --------
    >>> lock = StudyLock(".", "mine", print).acquire()
    >>> StudyLock(".", "other", print).acquire()
    Traceback (most recent call last):
    ...
    codesign.optimizer.errors.OptimizerError: ... is in use by study 'mine' (pid ...
    >>> lock.release()
    """

    def __init__(self, folder, study, log):
        self.folder, self.study, self.log = Path(folder), study, log
        self.path = self.folder / LOCK_NAME
        self._fd = None

    def acquire(self):
        """Take the lock, or refuse: another live study holds it.

        Returns
        -------
        StudyLock
            This lock (held until `release`).
        """
        if fcntl is None:
            self.log(f"{self.folder}: not locked (no fcntl on this system): run one study "
                     f"at a time in it")
            return self
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                holder = _read_info(fd)
                os.close(fd)
                if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise OptimizerError(f"cannot lock the output folder {self.folder} "
                                         f"({self.path}: {exc.strerror})") from None
                raise OptimizerError(
                    f"{self.folder} is in use by {_holder_text(holder)}: two studies in one "
                    f"folder would overwrite each other's results; wait for it to end, or "
                    f"use another --output-dir") from None
            # a holder that released the lock removed the file after we opened it: the
            # lock we got is on a file nobody else will open, so take it again
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            previous = _read_info(fd)
            if previous:
                self.log(f"{self.folder}: took over the lock of {_holder_text(previous)}, "
                         f"which ended without releasing it (killed, or its machine lost)")
            info = {"study": self.study, "pid": os.getpid(), "host": socket.gethostname(),
                    "started": datetime.datetime.now().isoformat(timespec="seconds")}
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps(info).encode(), 0)
            self._fd = fd
            return self

    def release(self):
        """Remove the lock file and release the lock (safe to call twice)."""
        fd, self._fd = self._fd, None
        if fd is None:
            return
        try:
            # only our own file: the folder may have been removed and made again since
            if os.stat(self.path).st_ino == os.fstat(fd).st_ino:
                os.unlink(self.path)
        except OSError:
            pass
        os.close(fd)

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


def _read_info(fd):
    try:
        text = os.pread(fd, 4096, 0).decode("utf-8", "replace")
        info = json.loads(text) if text.strip() else None
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) else None


# ---- results.json ----------------------------------------------------------------------------

def write_results(path, results):
    """Write results.json atomically: a temporary file, then a rename.

    Parameters
    ----------
    path : pathlib.Path
        The results file.
    results : dict
        {stage name: entry}.

    Raises
    ------
    codesign.optimizer.errors.OptimizerError
        If the file cannot be written (a full disk, no permission): naming the
        file and the error.  The temporary file is removed and the previous
        results file is left as it was.
    """
    path = Path(path)
    tmp = path.with_suffix(".json.tmp")
    text = json.dumps(results, indent=2)
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        kept = ("the previous one is as it was" if path.exists() else "no results file written")
        raise OptimizerError(f"cannot write {path}: {exc.strerror or exc} ({kept})") from None


def _cannot_write(path, exc):
    return OptimizerError(f"cannot write {path}: {exc.strerror or exc}")


def write_text(path, text):
    """Write one of a study's text files, naming it if that fails.

    Parameters
    ----------
    path : pathlib.Path
        The file.
    text : str
        Its content.

    Raises
    ------
    codesign.optimizer.errors.OptimizerError
        If it cannot be written: the file and the error (an OSError of a full
        disk names no file by itself).
    """
    try:
        Path(path).write_text(text)
    except OSError as exc:
        raise _cannot_write(path, exc) from None


@contextlib.contextmanager
def writing(path, newline=None):
    """Open one of a study's files for writing, naming it if that fails.

    Parameters
    ----------
    path : pathlib.Path
        The file.
    newline : str, optional
        As `open`'s (the csv module wants "").

    Yields
    ------
    file
        The open text file.

    Raises
    ------
    codesign.optimizer.errors.OptimizerError
        If it cannot be opened or written: the file and the error.
    """
    try:
        with open(path, "w", newline=newline) as f:
            yield f
    except OSError as exc:
        raise _cannot_write(path, exc) from None


def entry_digest(entry, run_hash):
    """The digest of a results.json entry: its content (but its ``study`` table) and the run's hash.

    Parameters
    ----------
    entry : dict
        The entry.
    run_hash : str
        The run's hash (the ``study`` table's ``hash``).

    Returns
    -------
    str
        A hexadecimal SHA-256 digest; the same for the entry read back from the file.

    Examples
    --------
    >>> entry_digest({"cost": 1.0, "design": {"c": 2.0}}, "h") == entry_digest(
    ...     {"design": {"c": 2.0}, "cost": 1.0, "study": {"wall_s": 3.0}}, "h")
    True
    >>> entry_digest({"cost": 1.0}, "h") == entry_digest({"cost": -1.0}, "h")
    False
    """
    body = {k: v for k, v in entry.items() if k not in ("study", DIGEST_KEY)}
    # through JSON and back: the digest of what the file holds (keys as strings, lists)
    text = json.dumps(json.loads(json.dumps(body)), sort_keys=True)
    return hashlib.sha256((run_hash + "\n" + text).encode()).hexdigest()


def _damaged(path, what):
    return OptimizerError(f"--resume: {path} is damaged: {what}; remove it, or run without "
                          f"--resume (which starts the study afresh and replaces it)")


def read_results(path):
    """The entries of an earlier run's results.json, for ``--resume``.

    Parameters
    ----------
    path : pathlib.Path
        The results file.

    Returns
    -------
    dict
        {stage name: entry} as read; {} when there is no file.

    Raises
    ------
    codesign.optimizer.errors.OptimizerError
        If the file is unreadable, empty, not UTF-8, not JSON, or not a table of
        stage entries each a table with a ``study`` table: one line naming the
        file, what is wrong and what to do.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return {}
    except OSError as exc:
        raise OptimizerError(f"--resume: cannot read {path}: {exc.strerror}") from None
    if not data.strip():
        raise _damaged(path, "it is empty")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _damaged(path, f"it is not UTF-8 text (byte {exc.start})") from None
    try:
        old = json.loads(text)
    except json.JSONDecodeError as exc:
        raise _damaged(path, f"it is not valid JSON ({exc.msg} at line {exc.lineno} column "
                             f"{exc.colno}; cut short?)") from None
    if not isinstance(old, dict):
        raise _damaged(path, f"it holds {_json_kind(old)}, not a table of stage entries")
    for name, entry in old.items():
        if not isinstance(entry, dict):
            raise _damaged(path, f"its entry {name!r} is {_json_kind(entry)}, not a table")
        study = entry.get("study")
        if not isinstance(study, dict) or not isinstance(study.get("hash"), str):
            raise _damaged(path, f"its entry {name!r} has no `study` table with a `hash` "
                                 f"(found {_json_kind(study)})")
    return old


def _json_kind(value):
    kinds = {type(None): "null", bool: "a boolean", int: "a number", float: "a number",
             str: "a string", list: "a list", dict: "a table"}
    return kinds.get(type(value), type(value).__name__)


def _entry_problem(entry, stage, spec, run_hash):
    """Why a stage's entry (of this study, same hash) cannot be kept, or None."""
    design = entry.get("design")
    if not isinstance(design, dict):
        return "it has no `design` table"
    missing = [n for n in spec.design if not _is_number(design.get(n))]
    if missing:
        return f"its design lacks a value of {', '.join(missing)}"
    if not _is_number(entry.get("cost")):
        return "it has no `cost` number"
    absent = [k for k in REQUIRED_FIELDS.get(stage.type, ()) if k not in entry]
    if absent:
        return f"it lacks {', '.join(absent)}"
    if DIGEST_KEY not in entry:
        return f"it has no {DIGEST_KEY} (written by an older codesign)"
    if entry[DIGEST_KEY] != entry_digest(entry, run_hash):
        return "its content was changed after it was written (its entry_sha256 does not match)"
    return None


def _is_number(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _what_differs(old_study, hashes, run_options):
    """The parts of the run's hash that differ from an entry's, in words."""
    old_hashes = old_study.get("hashes")
    if not isinstance(old_hashes, dict):
        return None
    words = {"study_file": "the study file (after overrides)", "fmu": "the FMU's bytes",
             "hook_files": "the Python files it names (screens, functions)"}
    out = [words.get(k, k) for k in hashes if old_hashes.get(k) != hashes[k]]
    old_options = old_study.get("run_options") or {}
    out += [f"{k} {old_options.get(k)!r} there, {v!r} now" for k, v in run_options.items()
            if old_options.get(k) != v]
    return out


def kept_stages(old, spec, run_hash, path, log, *, hashes=None, run_options=None):
    """The finished stages of an earlier run that ``--resume`` keeps: a prefix of the study's.

    A stage is kept when its entry has the run's hash (the same study file
    after overrides, FMU, named Python files and run options), is complete
    and is unchanged since it was written; at the first that is not, a line
    says why, and it and the stages after it run again.

    Parameters
    ----------
    old : dict
        `read_results`' entries.
    spec : codesign.optimizer.study.spec.StudySpec
        The study.
    run_hash : str
        This run's hash.
    path : pathlib.Path
        The results file (for the messages).
    log : callable
        ``log(line)`` gets the line that says why a stage is run again.
    hashes : dict, optional
        The parts of the run's hash ({part: digest}), to say which one differs.
    run_options : dict, optional
        The run options in the hash ({name: value}), to say which one differs.

    Returns
    -------
    dict
        {stage name: entry}.

    Raises
    ------
    codesign.optimizer.errors.OptimizerError
        If the file holds another study's results (the first stage's hash
        differs in the study file or the FMU, or none of its entries is one of
        this study's stages): resuming would replace them.
    """
    hashes, run_options = hashes or {}, run_options or {}
    kept = {}
    for stage in spec.stages:
        entry = old.get(stage.name)
        if entry is None:
            break
        study = entry["study"]
        if study["hash"] != run_hash:
            differs = _what_differs(study, hashes, run_options)
            same_study = differs is not None and all(
                study["hashes"].get(k) == v for k, v in hashes.items())
            if not kept and not same_study:
                detail = f": {'; '.join(differs)}" if differs else ""
                raise OptimizerError(
                    f"--resume: {path} was written by another study or FMU (its hash "
                    f"differs{detail}); run without --resume, or use another --output-dir")
            why = "; ".join(differs) if differs else "its hash differs"
            log(f"{stage.name}: not kept from {path}: it was run with other options ({why}); "
                f"running it again")
            break
        problem = _entry_problem(entry, stage, spec, run_hash)
        if problem is not None:
            log(f"{stage.name}: not kept from {path}: {problem}; running it again")
            break
        kept[stage.name] = entry
    if not kept and old and not any(s.name in old for s in spec.stages):
        raise OptimizerError(
            f"--resume: {path} was written by another study (its stages {', '.join(old)} are "
            f"none of this study's); run without --resume, or use another --output-dir")
    return kept
