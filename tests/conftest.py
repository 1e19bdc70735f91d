import os

# two XLA host devices so the sharded paths are exercised on any machine; set before jax starts
os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
os.environ.setdefault("MPLBACKEND", "Agg")
# the CLI's persistent compilation cache (cli.cache_dir): one fresh folder per test session, so
# the tests never touch the user's ~/.cache and the CLI runs of one session share their programs
import atexit, shutil, tempfile  # noqa: E401,E402
if "UKJAX_CACHE_DIR" not in os.environ:
    os.environ["UKJAX_CACHE_DIR"] = tempfile.mkdtemp(prefix="ukjax-test-cache-")
    atexit.register(shutil.rmtree, os.environ["UKJAX_CACHE_DIR"], True)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
