"""Test-only crash injection for tests/hostile/test_containment.py, loaded by Python at start-up when this folder is
on PYTHONPATH (the containment server puts it there; nothing else does). With MESHBAKE_HOSTILE_CRASH set, e.g.
"11=segv,12=abort,13=oom,14=oomkill,15=hang:60", baker.pipeline.bake_files misbehaves for bakes whose settings.seed
is listed, on every attempt, the way a bake that hits a bad input would:
- segv: reads address 0 (SIGSEGV); abort: os.abort() (SIGABRT);
- oom: caps the address space (RLIMIT_AS) 256 MiB above what is mapped and allocates past it (MemoryError); the cap
  is lifted again as the error leaves;
- oomkill: what the kernel's OOM killer does: SIGKILL;
- hang:S: sleeps S seconds without looking at cancels (a stuck kernel).
Every other bake runs untouched."""
import os

_RULES = os.environ.get("MESHBAKE_HOSTILE_CRASH", "")

if _RULES:
    import importlib.abc
    import importlib.util
    import sys

    def _parse(text):
        rules = {}
        for part in text.split(","):
            seed, _, action = part.strip().partition("=")
            if seed.isdigit() and action:
                rules[int(seed)] = action
        return rules

    def _act(action):
        mode, _, arg = action.partition(":")
        if mode == "segv":
            import ctypes

            ctypes.string_at(0)
        elif mode == "abort":
            os.abort()
        elif mode == "oomkill":
            import signal

            os.kill(os.getpid(), signal.SIGKILL)
        elif mode == "oom":
            import resource

            with open("/proc/self/statm") as f:
                mapped = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
            soft, hard = resource.getrlimit(resource.RLIMIT_AS)
            resource.setrlimit(resource.RLIMIT_AS, (mapped + (256 << 20), hard))
            try:
                hog = bytearray(1 << 30)  # past the cap: MemoryError
                del hog
            finally:
                resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
        elif mode == "hang":
            import time

            time.sleep(float(arg or 60))

    def _patch(module):
        rules = _parse(_RULES)
        original = module.bake_files

        def bake_files(low, high, outdir, settings, *args, **kwargs):
            action = rules.get(getattr(settings, "seed", None))
            if action:
                _act(action)
            return original(low, high, outdir, settings, *args, **kwargs)

        module.bake_files = bake_files

    class _AfterImport(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            if name != "baker.pipeline":
                return None
            sys.meta_path.remove(self)
            spec = importlib.util.find_spec(name)
            if spec is None or spec.loader is None:
                return spec
            run = spec.loader.exec_module

            def exec_module(module):
                run(module)
                _patch(module)

            spec.loader.exec_module = exec_module
            return spec

    sys.meta_path.insert(0, _AfterImport())
