"""One BLAS thread in every process (hil_gateway.rt.limit_numeric_threads), also after numpy is loaded."""

from __future__ import annotations

import json
import os
import subprocess
import sys

PROBE = """
import json, numpy
from threadpoolctl import threadpool_info
before = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
from hil_gateway.rt import limit_numeric_threads
report = limit_numeric_threads()
after = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
import os
print(json.dumps({"before": before, "after": after, "env": os.environ["OPENBLAS_NUM_THREADS"],
                  "report": report["threads"]}))
"""


def test_limit_applies_after_numpy_is_imported() -> None:
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    env["OPENBLAS_NUM_THREADS"] = "2"  # as if a user had asked for more: the gateway overrides it
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True)
    got = json.loads(out.stdout)
    assert got["before"] and max(got["before"]) == 2
    assert got["after"] == [1] * len(got["after"])
    assert got["env"] == "1" and got["report"] == 1


def test_every_command_goes_through_the_limit(monkeypatch) -> None:
    from hil_gateway import cli

    calls = []
    monkeypatch.setattr(cli, "limit_numeric_threads", lambda: calls.append(1))
    assert cli.main(["busload"]) in (0, 1)
    assert calls == [1]
