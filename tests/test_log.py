"""One log format: text for people, JSON lines for machines."""

from __future__ import annotations

import io
import json
import logging

from facadebot.log import setup_logging


def test_json_lines_carry_extras() -> None:
    stream = io.StringIO()
    setup_logging(logging.INFO, json_lines=True, stream=stream)
    logging.getLogger("facadebot.test").info("fix %d", 3, extra={"hdop": 0.9})
    logging.getLogger("facadebot.test").debug("hidden")
    lines = stream.getvalue().splitlines()
    assert len(lines) == 1
    record = json.loads(lines[0])
    assert record["msg"] == "fix 3"
    assert record["level"] == "INFO"
    assert record["hdop"] == 0.9
    assert record["logger"] == "facadebot.test"
    assert record["ts"].endswith("Z")


def test_text_lines() -> None:
    stream = io.StringIO()
    setup_logging(logging.DEBUG, stream=stream)
    logging.getLogger("facadebot.x").warning("lost %s", "gps", extra={"age_s": 3.5})
    line = stream.getvalue().strip()
    assert line.endswith(" WARNING facadebot.x: lost gps age_s=3.5")
