"""``pamrig watch``: a live page in the browser, fed from a run file while it is written.

The watcher is its own process and only reads: it opens the run file with SWMR and
without a file lock, refreshes the datasets, and serves one page and a JSON endpoint
from a local web server bound to 127.0.0.1 (docs/cli.md). Nothing it does can slow,
block or stop the acquisition; if it crashes, the run goes on.

- :mod:`.live`: follows one run file (or the newest in a folder) and builds its state;
- :mod:`.server`: the HTTP server (standard library), the page and the endpoints;
- :mod:`.launch`: starts a watcher beside ``pamrig run NAME --watch``.
"""
