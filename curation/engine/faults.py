"""Fault-injection stages for chaos tests of the engine (put them in ``engine.stages``).

``FaultStage`` misbehaves on objects whose file name contains a marker:
``__abort__`` calls ``os.abort()`` (a native crash), ``__hang__`` sleeps past any
timeout, ``__hog__`` allocates memory until the supervisor kills it, ``__raise__``
raises an unexpected exception. Every other object passes through unchanged.
"""

import os
import time

import numpy as np

from curation.engine.stages import Stage


class FaultStage(Stage):
    name = "fault"

    def run(self, record):
        base = os.path.basename(record.source_uri)
        if "__abort__" in base:
            os.abort()
        if "__hang__" in base:
            time.sleep(3600)
        if "__hog__" in base:
            hog = []
            while True:
                hog.append(np.ones(8 * 2**20))  # 64 MiB, touched
                time.sleep(0.01)
        if "__raise__" in base:
            raise RuntimeError("injected fault")
        return record
