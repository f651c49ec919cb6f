"""The job store: one SQLite database in WAL mode under the data directory.

The store is the durable truth: a job is ``queued`` here before any worker sees it, so a
restart finds every job that was queued or running and runs it again.
"""

from __future__ import annotations

import json
import sqlite3
import threading
from dataclasses import asdict
from pathlib import Path
from typing import Any

from .model import Job, JobError, JobInput, JobResult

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
    queue_seq INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX IF NOT EXISTS jobs_status ON jobs(status, queue_seq);
"""

_COLUMNS = ("status", "progress", "stage", "started_at", "finished_at", "error", "result", "attempts")


class JobStore:
    """Thread-safe access to the jobs table (one connection, serialised by a lock)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._lock = threading.Lock()
        self._db = sqlite3.connect(path, check_same_thread=False, isolation_level=None, timeout=30)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.executescript(_SCHEMA)
        row = self._db.execute("SELECT COALESCE(MAX(queue_seq), 0) FROM jobs").fetchone()
        self._seq = int(row[0])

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
        with self._lock:
            self._seq += 1
            cur = self._db.execute(
                "INSERT OR IGNORE INTO jobs (id, status, progress, stage, options, input, created_at,"
                " started_at, finished_at, error, result, attempts, queue_seq)"
                " VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?)",
                (
                    job.id,
                    job.status,
                    job.progress,
                    job.stage,
                    json.dumps(job.options),
                    json.dumps(asdict(job.input)),
                    job.created_at,
                    job.started_at,
                    job.finished_at,
                    _dump(job.error),
                    _dump(job.result),
                    job.attempts,
                    self._seq,
                ),
            )
            return cur.rowcount == 1

    def get(self, job_id: str) -> Job | None:
        with self._lock:
            row = self._db.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
            names = [d[0] for d in self._db.execute("SELECT * FROM jobs LIMIT 0").description]
        return _job(dict(zip(names, row, strict=True))) if row else None

    def save(self, job: Job, *, requeue: bool = False) -> None:
        """Write the mutable fields of ``job``; ``requeue`` puts it at the back of the queue."""
        values: list[Any] = [
            job.status,
            job.progress,
            job.stage,
            job.started_at,
            job.finished_at,
            _dump(job.error),
            _dump(job.result),
            job.attempts,
        ]
        sets = ", ".join(f"{c} = ?" for c in _COLUMNS)
        with self._lock:
            if requeue:
                self._seq += 1
                sets += ", queue_seq = ?, input = ?"
                values += [self._seq, json.dumps(asdict(job.input))]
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


def _dump(value: JobError | JobResult | None) -> str | None:
    return None if value is None else json.dumps(asdict(value))


def _job(row: dict[str, Any]) -> Job:
    error = json.loads(row["error"]) if row["error"] else None
    result = json.loads(row["result"]) if row["result"] else None
    return Job(
        id=row["id"],
        status=row["status"],
        progress=row["progress"],
        stage=row["stage"],
        options=json.loads(row["options"]),
        input=JobInput(**json.loads(row["input"])),
        created_at=row["created_at"],
        started_at=row["started_at"],
        finished_at=row["finished_at"],
        error=JobError(**error) if error else None,
        result=JobResult(**result) if result else None,
        attempts=row["attempts"],
    )
