"""``armlab emulate-can``: the CANopen device emulator on a python-can bus."""

from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulate-can", help="play the amplifier and DAQ of a rig on a CAN bus (simulated plant)",
                       description="Emulate the CANopen devices of a rig (CiA 402 amplifier(s), CiA 401 DAQ) on a "
                                   "python-can bus, driven by the simulated plant, so the server's canopen driver "
                                   "can be rehearsed without hardware. See docs/canopen.md.")
    p.add_argument("--rig", required=True, help="rig TOML file or built-in rig name")
    p.add_argument("--interface", default="socketcan", help="python-can interface (default socketcan)")
    p.add_argument("--channel", default="vcan0", help="python-can channel (default vcan0)")
    p.add_argument("--bitrate", type=int, help="bit/s")
    p.add_argument("--map", dest="map_file", help="mapping file (default: drivers/canopen_map.toml)")
    p.add_argument("--effect", action="append", default=[], metavar="ID:param=value",
                   help="hidden effect of the emulated plant, repeatable")
    p.add_argument("--seed", type=int, help="noise seed")
    p.add_argument("--no-noise", action="store_true", help="ideal sensors")
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    p.add_argument("--fault-after", type=int, metavar="N", help="fault injection: the first amplifier goes to the "
                   "CiA 402 fault state after N SYNCs (0: at boot) and sends its EMCY, until a fault reset")
    p.add_argument("--fault-code", type=lambda v: int(v, 0), default=0x2310, metavar="CODE",
                   help="the injected fault's error code (default 0x2310, continuous over-current)")
    p.set_defaults(func=run_emulate)


def run_emulate(args: argparse.Namespace) -> int:
    import time

    from drivers.emulator import CanEmulator
    from plant.errors import InputError
    from plant.rig import load_rig

    rig = load_rig(args.rig)
    if args.fault_after is not None and args.fault_after < 0:
        raise InputError(f"--fault-after {args.fault_after}: must be a number of SYNCs >= 0")
    if not 0x1000 <= args.fault_code <= 0xFFFF:
        raise InputError(f"--fault-code 0x{args.fault_code:X}: must be an error code in [0x1000, 0xFFFF]")
    cfg = {"interface": args.interface, "channel": args.channel}
    if args.bitrate:
        cfg["bitrate"] = args.bitrate
    if args.interface == "virtual":
        print("note: python-can's 'virtual' bus exists only inside one process; use the canopen driver's "
              "'emulator' option for that, or socketcan (vcan) / a real adapter here", file=sys.stderr)
    emu = CanEmulator(rig, cfg, map_file=args.map_file, effects=args.effect, seed=args.seed,
                      noise=not args.no_noise, fault_after=args.fault_after, fault_code=args.fault_code)
    nodes = ", ".join(f"{n.name} (node {n.node_id}, {n.profile})" for n in emu.map.nodes)
    try:
        emu.start()
    except Exception as exc:   # python-can: CanInterfaceNotImplementedError, CanInitializationError, OSError …
        raise InputError(bus_problem(args.interface, args.channel, exc)) from None
    try:
        print(f"emulating {rig.name} on {args.interface}:{args.channel}: {nodes}; Ctrl-C to stop", file=sys.stderr)
        t0 = time.monotonic()
        last = -1
        try:
            while args.duration is None or time.monotonic() - t0 < args.duration:
                time.sleep(min(2.0, args.duration or 2.0))
                if emu.syncs != last:
                    print(f"  {emu.syncs} SYNCs, plant t = {emu.stepper.t:.3f} s", file=sys.stderr)
                    last = emu.syncs
        except KeyboardInterrupt:
            pass
    finally:
        emu.stop()
    return 0


def bus_problem(interface: str, channel: str, exc: BaseException) -> str:
    """One line: which bus could not be opened, python-can's reason, and what to do."""
    why = " ".join(str(exc).split()) or type(exc).__name__
    try:
        import can

        known = ", ".join(sorted(can.VALID_INTERFACES))
    except ImportError:
        return f"--interface {interface!r}: python-can is not installed (pip install python-can)"
    if interface not in can.VALID_INTERFACES:
        return f"--interface {interface!r}: not a python-can interface ({why}); known: {known}"
    hint = ("create a virtual bus: sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && "
            "sudo ip link set up vcan0" if interface == "socketcan" else "check the adapter and its driver")
    return f"--interface {interface!r} --channel {channel!r}: cannot open the CAN bus ({type(exc).__name__}: {why}); {hint}"
