"""Recorded Warp launches replayed cheaply (the per-step kernels and the neighbour builds)."""

from __future__ import annotations

import ctypes


class ReplayLaunch:
    """A recorded launch replayed with its packed arguments.

    On the CPU, ``warp.Launch.launch`` still rebuilds the ctypes argument struct each call
    (~50 us for the contact kernel); after the first launch the struct is built once and the
    kernel entry point is called directly. Falls back to ``Launch.launch`` if Warp's internals differ.
    """

    def __init__(self, cmd):
        self.cmd = cmd
        self._fast = None
        self._tried = not cmd.device.is_cpu

    def launch(self) -> None:
        if self._fast is not None:
            self._fast(*self._refs)
            return
        self.cmd.launch()
        if not self._tried:
            self._tried = True
            try:
                params = self.cmd.params
                key = (tuple(type(p) for p in params[1:]), False)
                ArgsStruct, fields = self.cmd.kernel._invoke_cache[key]
                args = ArgsStruct()
                for i, field in enumerate(fields):
                    setattr(args, field[0], params[1 + i])
                self._args = args
                self._refs = (ctypes.byref(params[0]), ctypes.byref(args))
                self._fast = self.cmd.hooks.forward
            except Exception:  # pragma: no cover - depends on the Warp version
                self._fast = None


def replay(commands) -> list:
    """Replayable versions of recorded launches (``wp.launch(..., record_cmd=True)``)."""
    return [ReplayLaunch(cmd) for cmd in commands]
