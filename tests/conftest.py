import os

# Notebooks and long loops shorten themselves under this flag.
os.environ.setdefault("BIACT_TEST_MODE", "1")
