"""The job store: one SQLite database in WAL mode under the data directory.

The store is the durable truth: a job is ``queued`` here before any worker sees it, so a
restart finds every job that was queued or running and runs it again. Saved fracture patterns
live in the same database (``SqlitePatternStore``).
"""

from __future__ import annotations

import json
import sqlite3
import threading
from pathlib import Path
from typing import Any

from fracture.options import SavedPattern

from .model import Job, job_from_record, job_to_record, utc_now
from .patterns import StoredPattern

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    status TEXT NOT NULL,
    progress REAL NOT NULL DEFAULT 0,
    stage TEXT,
    options TEXT NOT NULL,
    input TEXT NOT NULL,
    created_at TEXT NOT NULL,
    started_at TEXT,
    finished_at TEXT,
    error TEXT,
    result TEXT,
    attempts INTEGER NOT NULL DEFAULT 0,
    queue_seq INTEGER NOT NULL DEFAULT 0,
    revision INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX IF NOT EXISTS jobs_status ON jobs(status, queue_seq);
CREATE TABLE IF NOT EXISTS patterns (
    id TEXT PRIMARY KEY,
    body TEXT NOT NULL,
    saved_at TEXT NOT NULL,
    saved_seq INTEGER NOT NULL
);
"""
#: columns added since the first schema, for data directories made before them
_ADDED_COLUMNS = {"revision": "INTEGER NOT NULL DEFAULT 0"}

_COLUMNS = ("status", "progress", "stage", "started_at", "finished_at", "error", "result", "attempts", "revision")
#: the columns that hold a part of the record as JSON
_JSON_COLUMNS = ("options", "input", "error", "result")


class JobStore:
    """Thread-safe access to the jobs table (one connection, serialised by a lock)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._lock = threading.Lock()
        self._db = sqlite3.connect(path, check_same_thread=False, isolation_level=None, timeout=30)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.executescript(_SCHEMA)
        have = {row[1] for row in self._db.execute("PRAGMA table_info(jobs)")}
        for name, decl in _ADDED_COLUMNS.items():
            if name not in have:
                self._db.execute(f"ALTER TABLE jobs ADD COLUMN {name} {decl}")
        row = self._db.execute("SELECT COALESCE(MAX(queue_seq), 0) FROM jobs").fetchone()
        self._seq = int(row[0])
        self.patterns = SqlitePatternStore(self._db, self._lock)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def ping(self) -> bool:
        try:
            with self._lock:
                self._db.execute("SELECT 1").fetchone()
            return True
        except sqlite3.Error:
            return False

    def insert(self, job: Job) -> bool:
        """Insert ``job``; False (and nothing written) when a job with its id exists."""
        row = _row(job)
        with self._lock:
            self._seq += 1
            row["queue_seq"] = self._seq
            names = ", ".join(row)
            cur = self._db.execute(
                f"INSERT OR IGNORE INTO jobs ({names}) VALUES ({', '.join('?' * len(row))})", tuple(row.values())
            )
            return cur.rowcount == 1

    def get(self, job_id: str) -> Job | None:
        with self._lock:
            cur = self._db.execute("SELECT * FROM jobs WHERE id = ?", (job_id,))
            row = cur.fetchone()
            names = [d[0] for d in cur.description]
        return _job(dict(zip(names, row, strict=True))) if row else None

    def save(self, job: Job, *, requeue: bool = False) -> None:
        """Write the mutable fields of ``job``; ``requeue`` puts it at the back of the queue."""
        row = _row(job)
        values: list[Any] = [row[c] for c in _COLUMNS]
        sets = ", ".join(f"{c} = ?" for c in _COLUMNS)
        with self._lock:
            if requeue:
                self._seq += 1
                sets += ", queue_seq = ?, input = ?"
                values += [self._seq, row["input"]]
            self._db.execute(f"UPDATE jobs SET {sets} WHERE id = ?", (*values, job.id))

    def delete(self, job_id: str) -> None:
        with self._lock:
            self._db.execute("DELETE FROM jobs WHERE id = ?", (job_id,))

    def unfinished(self) -> list[Job]:
        """Queued and running jobs, in queue order."""
        with self._lock:
            cur = self._db.execute("SELECT * FROM jobs WHERE status IN ('queued', 'running') ORDER BY queue_seq")
            names = [d[0] for d in cur.description]
            rows = cur.fetchall()
        return [_job(dict(zip(names, row, strict=True))) for row in rows]

    def pinned_inputs(self) -> set[str]:
        with self._lock:
            rows = self._db.execute(
                "SELECT json_extract(input, '$.sha256') FROM jobs WHERE status IN ('queued', 'running')"
            ).fetchall()
        return {r[0] for r in rows}

    def counts(self) -> dict[str, int]:
        with self._lock:
            rows = self._db.execute("SELECT status, COUNT(*) FROM jobs GROUP BY status").fetchall()
        return {status: int(n) for status, n in rows}


def _row(job: Job) -> dict[str, Any]:
    """The job's record (``model.job_to_record``) as column values: its parts as JSON text."""
    record = job_to_record(job)
    for name in _JSON_COLUMNS:
        if record[name] is not None:
            record[name] = json.dumps(record[name])
    return record


def _job(row: dict[str, Any]) -> Job:
    record = {k: v for k, v in row.items() if k != "queue_seq"}
    for name in _JSON_COLUMNS:
        if record[name]:
            record[name] = json.loads(record[name])
    return job_from_record(record)


class SqlitePatternStore:
    """Saved patterns in the job database (``patterns.PatternStore``); shares its connection and lock."""

    def __init__(self, db: sqlite3.Connection, lock: threading.Lock) -> None:
        self._db = db
        self._lock = lock

    def save(self, pattern: SavedPattern) -> tuple[StoredPattern, bool]:
        stored = StoredPattern(pattern.id, pattern, utc_now())
        body = pattern.model_dump_json()
        with self._lock:
            seq = int(self._db.execute("SELECT COALESCE(MAX(saved_seq), 0) + 1 FROM patterns").fetchone()[0])
            created = self._db.execute(
                "INSERT OR IGNORE INTO patterns (id, body, saved_at, saved_seq) VALUES (?,?,?,?)",
                (stored.id, body, stored.saved_at, seq),
            ).rowcount
            if not created:  # the same sites and noise: its name and description are the latest save's
                self._db.execute(
                    "UPDATE patterns SET body = ?, saved_at = ?, saved_seq = ? WHERE id = ?",
                    (body, stored.saved_at, seq, stored.id),
                )
        return stored, bool(created)

    def get(self, pattern_id: str) -> StoredPattern | None:
        with self._lock:
            row = self._db.execute("SELECT id, body, saved_at FROM patterns WHERE id = ?", (pattern_id,)).fetchone()
        return _pattern(row) if row else None

    def all(self) -> list[StoredPattern]:
        with self._lock:
            rows = self._db.execute("SELECT id, body, saved_at FROM patterns ORDER BY saved_seq DESC").fetchall()
        return [_pattern(row) for row in rows]


def _pattern(row: tuple[str, str, str]) -> StoredPattern:
    return StoredPattern(row[0], SavedPattern.model_validate_json(row[1]), row[2])
