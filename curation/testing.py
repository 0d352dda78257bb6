"""Fault-injection stages for chaos tests of the engine (put them in ``engine.stages``).

``FaultStage`` misbehaves on objects whose file name contains a marker:
``__abort__`` calls ``os.abort()`` (a native crash), ``__hang__`` sleeps past any
timeout, ``__hog__`` allocates memory until the supervisor kills it, ``__raise__``
raises an unexpected exception. Every other object passes through unchanged.
"""

import os
import time

from curation.stages import Stage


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
                hog.append(bytearray(64 * 2**20))
                for i in range(0, len(hog[-1]), 4096):
                    hog[-1][i] = 1
        if "__raise__" in base:
            raise RuntimeError("injected fault")
        return record
