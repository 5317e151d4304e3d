"""The capture-stream commands' input errors (exit 2, naming the input) and `worker status`."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from facadebot.config.schema import ShardSection, StoreSection
from facadebot.worker.store import Store

from .conftest import CliResult
from .test_worker import capture, pass_event


def test_bad_arguments_are_input_errors_that_name_the_input(
    cli: Callable[..., CliResult], tmp_path: Path
) -> None:
    cases = [
        (["worker", "status", "--store", str(tmp_path)], "no frame store"),
        (["worker", "status"], "--store"),
        (["capture", "replay", str(tmp_path / "nope"), "--wall", "1"], "not a folder of frames"),
        (["capture", "replay", str(tmp_path), "--wall", "1"], "no PNG or JPEG"),
        (["zenoh-router"], "--listen"),
        (["worker", "--store", str(tmp_path), "--listen", "127.0.0.1:7447"], "endpoints are"),
    ]
    for args, message in cases:
        result = cli(*args)
        assert result.code == 2, (args, result)
        assert message in result.err, (args, result.err)


def test_worker_status_lists_robots_walls_frames_and_mosaics(
    cli: Callable[..., CliResult], tmp_path: Path
) -> None:
    store = Store(
        StoreSection(dir=tmp_path, min_free_bytes=0),
        shard=ShardSection(),
        worker_id="w",
        key_prefix="facadebot",
    )
    store.ingest([capture(0), capture(1), capture(2, wall=5), pass_event(7, (0, 1))])
    store.close()
    text = cli("worker", "status", "--store", tmp_path)
    assert text.code == 0
    lines = text.out.splitlines()
    assert lines[0].split() == ["robot", "wall", "frames", "mosaic", "folder", "/", "detail"]
    assert lines[2].split()[:4] == ["truck-1", "2", "2", "queued"]
    assert lines[3].split()[:4] == ["truck-1", "5", "1", "none"]
