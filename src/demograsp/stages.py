"""Resumable stage runner: each stage writes its outputs atomically and records its time.

A stage whose outputs already exist (and whose recorded inputs are unchanged) is skipped on a
re-run, so an interrupted job keeps what it finished and resumes where it stopped.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from demograsp.io import write_json


@dataclass
class StageRecord:
    name: str
    seconds: float
    cached: bool
    outputs: list[str]
    key: str = ""


@dataclass
class StageRunner:
    """Runs named stages under `out`; the ledger `out/stages.json` holds times and input keys."""

    out: Path
    resume: bool = True
    log: Callable[[str], None] | None = print
    records: list[StageRecord] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self._ledger_path = self.out / "stages.json"
        try:
            self._ledger: dict[str, Any] = json.loads(self._ledger_path.read_text())
        except (OSError, json.JSONDecodeError):
            self._ledger = {}

    @staticmethod
    def key_of(*parts: Any) -> str:
        return hashlib.sha1(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def run(self, name: str, outputs: list[Path], fn: Callable[[], Any], key: str = "") -> bool:
        """Run `fn` unless every output exists and the ledger has the same key. Returns whether
        it ran."""
        outputs = [Path(p) for p in outputs]
        prev = self._ledger.get(name)
        if (self.resume and outputs and all(p.exists() for p in outputs) and prev
                and prev.get("key") == key):
            self.records.append(StageRecord(name, float(prev.get("seconds", 0.0)), True,
                                            [str(p) for p in outputs], key))
            if self.log:
                self.log(f"[{name}] done before, kept ({prev.get('seconds', 0):.1f} s then)")
            return False
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        missing = [str(p) for p in outputs if not p.exists()]
        if missing:
            raise RuntimeError(f"stage {name} did not write {', '.join(missing)}")
        self.records.append(StageRecord(name, dt, False, [str(p) for p in outputs], key))
        self._ledger[name] = {"seconds": round(dt, 3), "key": key,
                              "outputs": [str(p) for p in outputs]}
        write_json(self._ledger_path, self._ledger)
        if self.log:
            self.log(f"[{name}] {dt:.1f} s")
        return True

    def timings(self) -> dict[str, float]:
        return {r.name: r.seconds for r in self.records}
