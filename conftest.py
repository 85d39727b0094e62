"""Suite-wide test ordering (at the repository root: a conftest in tests/ would put tests/ on sys.path,
where tests/plant, tests/armlab … would shadow the real packages as namespace packages).

The browser tests run last: Playwright's sync API keeps an asyncio loop
running in the main thread for as long as its browser fixture lives, and any
later ``asyncio.run()`` (the replay tests, for one) would then fail with
"cannot be called from a running event loop".
"""

from __future__ import annotations


def pytest_collection_modifyitems(session, config, items):
    def last(item) -> bool:
        return "/e2e/" in str(item.fspath).replace("\\", "/") or item.get_closest_marker("browser") is not None

    items[:] = [i for i in items if not last(i)] + [i for i in items if last(i)]
