"""Test-session settings.

The command line (`jaxmorph.cli.main`, called in-process by several tests) switches JAX's persistent
compilation cache on in the user's cache folder.  The tests keep it off unless a test sets it up in
its own temporary folder (tests/test_compile_cache.py does, in subprocesses), so that a test run
never writes into the user's cache.
"""

import os

os.environ.setdefault("JAXMORPH_CACHE_DIR", "off")
