"""``fincontroller run --config FILE [--set KEY=VALUE]…``: the controller service (daemon).

Start-up: validate the configuration, building the fin servo as part of it (a bad key or
value names the key; exit 2 before the bus is touched), build the codec and the bus, open
the operator socket (0660), start the real-time loop in its own thread (real-time settings
applied there and reported), then ``READY=1``. While running: ``STATUS=`` once a second,
``WATCHDOG=1`` only while the loop is healthy (its tick counter advances and it is not in
an overrun streak). SIGTERM/SIGINT: the loop stops at the next tick boundary, writes the
valve to neutral, sends a final status, and the process exits 0 well within 1 s.

Logs: structlog, JSON lines on stdout (for journald); the console renderer on a tty.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
from typing import Any

import structlog

from fincontroller.runtime.logoutput import LineWriter
from fincontroller.settings import ConfigError

EXIT_CONFIG = 2
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
SWITCH_INTERVAL_S = 1e-4
#: at shutdown the log thread gets this long to write the loop's last events; a thread
#: still writing then is blocked on stdout (docs/operator.md, "Stop")
LOG_FLUSH_TIMEOUT_S = 0.5
EXIT_STARTUP = 1
LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING}
LEVELS["error"] = logging.ERROR
WARNING_EVENTS = frozenset(
    {
        "fault_trip",
        "ccu_lost",
        "realtime_not_applied",
        "bus_down",
        "servo_error",
        "tick_error",
        "hpu_motor_stopped",
        "hpu_filter_clogged",
        "foreign_valve_command",
        "loop_crashed",  # was info: a dead loop thread (then loop_failed, exit 1)
        "shutdown_failed",
    }
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, metavar="FILE", help="service YAML")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="overrides",
        help="override a configuration key (dotted), repeatable",
    )
    parser.add_argument(
        "--check", action="store_true", help="validate the configuration and exit (0 if valid)"
    )


def configure_logging(
    level: str, fmt: str, writer: LineWriter
) -> structlog.typing.FilteringBoundLogger:
    """structlog to ``writer`` (stdout's lines, never raising): JSON, or the console
    renderer on a terminal."""
    try:
        tty = sys.stdout.isatty()
    except ValueError:  # stdout closed
        tty = False
    console = fmt == "console" or (fmt == "auto" and tty)
    renderer: Any = (
        structlog.dev.ConsoleRenderer() if console else structlog.processors.JSONRenderer()
    )
    structlog.configure(
        processors=[
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(LEVELS[level]),
        logger_factory=lambda *_args: writer,
        cache_logger_on_first_use=False,
    )
    return structlog.get_logger("fincontroller")


def main(args: argparse.Namespace) -> int:
    # A SIGTERM while starting (config, imports, the solver's first solve: about 0.5 s) is
    # noted and ends the start cleanly at the next step, exit 0; before, it killed the
    # process by the signal. (Before this line runs, the interpreter's default still does.)
    early: list[int] = []
    previous = {s: signal.signal(s, lambda n, _f: early.append(n)) for s in STOP_SIGNALS}
    try:
        return _main(args, early)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _stopped_while_starting(early: list[int]) -> bool:
    if early:
        print(f"fincontroller: stopped during start-up ({signal.Signals(early[0]).name})",
              file=sys.stderr)  # fmt: skip
    return bool(early)


def _main(args: argparse.Namespace, early: list[int]) -> int:
    # -- 1. configuration: nothing is opened before it is known to be valid
    from fincontroller.service_config import (
        can_codec,
        check_host,
        controller_config,
        fin_servo,
        load_service_config,
    )

    try:
        cfg = load_service_config(args.config, args.overrides)
        ccfg = controller_config(cfg)
        servo = fin_servo(cfg, ccfg)  # the core's own checks (ESO, Riccati) are validation
        codec = can_codec(cfg)  # so is the DBC: parsed, every frame the loop uses present
    except ConfigError as exc:
        print(f"fincontroller: configuration error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    # What the configuration names on this machine (the socket's group): a start here needs
    # it, a --check of a target's configuration elsewhere only warns about it.
    try:
        check_host(cfg)
    except ConfigError as exc:
        if not args.check:
            print(f"fincontroller: configuration error: {exc}", file=sys.stderr)
            return EXIT_CONFIG
        print(f"fincontroller: warning: {exc} (a start on this machine would refuse it)",
              file=sys.stderr)  # fmt: skip
    # A service manager that asks for a watchdog (WATCHDOG_USEC) kills a daemon that never
    # feeds it: with service.watchdog false that would be every WatchdogSec, by SIGABRT.
    from fincontroller.runtime.sdnotify import watchdog_usec

    if not cfg.service.watchdog and watchdog_usec(os.environ) is not None:
        msg = (
            "service.watchdog is false, but the service manager asks for a watchdog "
            "(WATCHDOG_USEC is set: WatchdogSec= in the unit); it would kill the daemon"
        )
        if not args.check:
            print(f"fincontroller: configuration error: {msg}", file=sys.stderr)
            return EXIT_CONFIG
        print(f"fincontroller: warning: {msg}", file=sys.stderr)
    if args.check:
        print(f"fincontroller: configuration {args.config} is valid")
        return 0
    if _stopped_while_starting(early):
        return 0

    writer = LineWriter(sys.stdout)
    log = configure_logging(cfg.service.log_level, cfg.service.log_format, writer)
    svc = Service(cfg, ccfg, log, servo=servo, codec=codec, output=writer)
    svc.early_stop = early
    code = svc.run()
    # The objects frozen after start-up (realtime.gc_freeze) are never collected, so the
    # solver's native objects outlived the interpreter's teardown: proxsuite's bindings then
    # printed "nanobind: leaked …" warnings on stderr at every stop.
    import gc

    gc.unfreeze()
    if svc.output_blocked:
        # the log thread holds stdout's lock inside a write that never returns: the
        # interpreter's own flush of stdout at exit would wait for it (or abort): leave now,
        # the bus and the notify socket are closed, the valve was left neutral
        os._exit(code)
    return code


class Service:
    """Owns the threads and objects of one daemon run."""

    def __init__(
        self,
        cfg: Any,
        ccfg: Any,
        log: Any,
        *,
        servo: Any = None,
        codec: Any = None,
        output: LineWriter | None = None,
    ) -> None:
        self.cfg = cfg
        self.output = output  # the log's writer: its lost lines count in log_dropped
        self.output_blocked = False  # the log thread was stuck on stdout at shutdown
        self.ccfg = ccfg
        self.log = log
        self.servo = servo  # built during validation by main(); else built in run()
        self.codec = codec
        self.stop = threading.Event()
        self.rt_report: list[dict[str, object]] = []
        self.loop_error: BaseException | None = None
        self.early_stop: list[int] = []  # signals that came before run() handled them

    def _sink(self, event: str, fields: dict[str, Any]) -> None:
        level = "warning" if event in WARNING_EVENTS else "info"
        getattr(self.log, level)(event, **fields)

    def run(self) -> int:
        from fincontroller.can.bus import ManagedBus
        from fincontroller.can.codec import LOOP_RECEIVES, Codec
        from fincontroller.control.registry import build_fin_servo
        from fincontroller.runtime.control_socket import ControlServer
        from fincontroller.runtime.logqueue import LogQueue
        from fincontroller.runtime.loop import ControlLoop, RealClock
        from fincontroller.runtime.sdnotify import Notifier
        from fincontroller.service_config import bus_config

        cfg, log = self.cfg, self.log
        notifier = Notifier()
        try:
            codec = self.codec or Codec(cfg.can.dbc)
            servo = self.servo or build_fin_servo(cfg.controller.name, self.ccfg)
        except Exception as exc:
            log.error("startup_failed", stage="controller", error=str(exc))
            return EXIT_STARTUP
        logq = LogQueue(output=self.output)
        logq.start(self._sink)
        bus = ManagedBus(bus_config(cfg), receive=LOOP_RECEIVES, codec=codec)
        bus.reconnect_in_background()  # from this (non-real-time) thread; bus.close() stops it
        if not bus.healthy:  # the loop reports it as the bus fault and keeps retrying
            log.warning("bus_down", interface=cfg.can.interface, error=bus.last_error)
        clock = RealClock(spin_ns=cfg.loop.spin_us * 1000)
        loop = ControlLoop(cfg, servo, bus, codec, clock, log=logq)
        self.loop = loop
        server = ControlServer(cfg.service.socket, loop, cfg.service.socket_group)
        try:
            server.start()
        except OSError as exc:
            log.error("startup_failed", stage="socket", socket=cfg.service.socket, error=str(exc))
            logq.stop()
            bus.close()
            return EXIT_STARTUP

        def on_signal(signum: int, _frame: object) -> None:
            # a plain flag only: the handler runs on this (the supervising) thread, maybe
            # inside stop.wait() holding the Event's lock, where stop.set() would deadlock;
            # the loop sees the flag within a tick, ends, and its thread sets stop
            loop.request_stop()

        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)
        if self.early_stop:  # a SIGTERM came while starting: stop at the first tick
            log.info("stopping", reason="signal during start-up")
            loop.request_stop()

        # a non-real-time thread holding the GIL delays the loop by up to the switch
        # interval (5 ms by default): make the others hand it over quickly
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        rt_thread = threading.Thread(target=self._rt_main, name="fin-rt", daemon=True)
        log.info(
            "starting",
            channel=cfg.can.channel,
            interface=cfg.can.interface,
            controller=cfg.controller.name,
            rate_hz=cfg.loop.rate_hz,
            fin_rate_hz=cfg.loop.fin_rate_hz,
            socket=cfg.service.socket,
            watchdog_interval_s=notifier.watchdog_interval_s,
        )
        rt_thread.start()
        code = self._supervise(rt_thread, loop, notifier)

        notifier.stopping("stopping")
        server.stop()
        # flush the loop's events (loop_stopped…) before the last line; a log thread still
        # writing after the timeout is blocked on stdout (nobody reads it): then nothing more
        # is written (the final line would block this thread too, until systemd's SIGKILL)
        if not logq.stop(timeout_s=LOG_FLUSH_TIMEOUT_S) and self.output is not None:
            self.output.give_up("stdout blocked at shutdown (nobody reads it)")
            self.output_blocked = True
        status = loop.status()
        log.info(
            "final_status",
            mode=status["mode"],
            valve_ma=status["valve_ma"],
            faults=status["faults"],
            loop=status["loop"],
            log_dropped=status["log_dropped"],
            realtime=self.rt_report,
        )
        bus.close()
        notifier.close()
        return code

    def _rt_main(self) -> None:
        from fincontroller.runtime.rt import apply_thread_settings, check_required, freeze_gc

        loop = self.loop
        try:
            loop.warm_up()
            results = apply_thread_settings(self.cfg.realtime)
            frozen = freeze_gc(self.cfg.realtime)
            if frozen is not None:
                results.append(frozen)
            for r in results:
                self.rt_report.append(r.as_dict())
                event = "realtime_applied" if r.applied else "realtime_not_applied"
                loop.log.put(event, r.as_dict())
            check_required(self.cfg.realtime, results)  # before the loop writes the valve
            loop.start()
            loop.run()
        except BaseException as exc:  # the loop must never die silently
            self.loop_error = exc
            loop.log.put("loop_crashed", {"error": f"{type(exc).__name__}: {exc}"})
            if not loop.stopping:  # died before run() (warm-up, real-time settings)
                try:
                    loop.shutdown()  # valve neutral, final status
                except Exception as exc2:
                    loop.log.put("shutdown_failed", {"error": f"{type(exc2).__name__}: {exc2}"})
        finally:
            self.stop.set()

    def _supervise(self, rt_thread: threading.Thread, loop: Any, notifier: Any) -> int:
        wd = notifier.watchdog_interval_s if self.cfg.service.watchdog else None
        ready = False
        last_ticks = -1
        next_wd = time.monotonic()
        next_status = time.monotonic()
        streak = self.cfg.supervision.overrun_trip_streak
        while rt_thread.is_alive():
            self.stop.wait(0.02)
            if self.stop.is_set() and not rt_thread.is_alive():
                break
            now = time.monotonic()
            if not ready and loop.ticks > 0:
                ready = True
                notifier.ready(self._status_line(loop))
                self.log.info("ready", mode=loop.modes.mode.name)
            if ready and wd is not None and now >= next_wd:
                ticks = loop.ticks
                healthy = ticks > last_ticks and loop.overruns_in_row < streak
                last_ticks = ticks
                if healthy and not loop.stopping:
                    notifier.watchdog()
                next_wd = now + wd
            if ready and now >= next_status:
                notifier.status(self._status_line(loop))
                next_status = now + 1.0
        rt_thread.join(timeout=1.0)
        if self.loop_error is not None:
            self.log.error("loop_failed", error=repr(self.loop_error))
            return EXIT_STARTUP
        return 0

    @staticmethod
    def _status_line(loop: Any) -> str:
        try:
            s = loop.status()
        except Exception as exc:  # the supervising thread must go on (watchdog, stop)
            return f"status unavailable: {type(exc).__name__}: {exc}"
        faults = ",".join(s["faults"]) or "none"
        return (
            f"mode={s['mode']} authority={s['authority']} fin={s['fin_angle_deg']:.1f}deg "
            f"faults={faults} p99={s['loop']['lateness_p99_us']}us "
            f"overruns={s['loop']['overruns']}"
        )
