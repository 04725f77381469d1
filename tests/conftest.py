import os

import jax

# float64 in every test (the model's tolerances are round-off level).
jax.config.update("jax_enable_x64", True)

# Compiled programs are shared across test processes and runs through JAX's
# persistent cache (most of the suite's time is compilation). SORO_SPT_TEST_CACHE=0
# turns it off; the folder is the user's cache folder, never the repository.
if os.environ.get("SORO_SPT_TEST_CACHE", "1") != "0":
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    folder = os.path.join(base, "soro_spt", "jax-tests")
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        folder = None
    if folder:
        jax.config.update("jax_compilation_cache_dir", folder)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
