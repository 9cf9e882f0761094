#!/usr/bin/env python3
"""Asks `careful serve` over its rpc port (/careful/rpc) and prints the reply, one line each.

Uses YARP's own Python bindings (`import yarp`), an RpcClient connected to the service: what
`yarp rpc /careful/rpc` does when a person types the words. `status` (the default) answers the
service's state, `models` the loaded models, `help` the commands the port takes; each reply is
`[many] "line" …` (help: `[many] ("line" …)`), printed here one line each. With more than one
command, each reply comes after a `> COMMAND` line.

  ask_status.py [--name /me/rpc] [--remote /careful/rpc] [--timeout S] [status] [models] [help]

Only these read-only words: this example never resets or stops the service.
"""

import argparse
import os
import sys

# YARP prints its info lines ("Port … active at …") on stdout, where the answers go; YARP_QUIET
# keeps its warnings and errors (on stderr). Read when the library loads, so set before the import.
os.environ.setdefault("YARP_QUIET", "1")
try:
    import yarp
except ImportError as _e:
    sys.exit("ask_status: cannot import yarp (%s): install YARP's Python bindings (scripts/setup.sh --yarp "
             "builds them into ~/.cache/careful/yarp-venv; or `pip install yarp-middleware`, or conda-forge "
             "`yarp-python`) and run this with that python" % _e)

COMMANDS = ("status", "models", "help")


def reply_lines(reply):
    """The lines of a reply: the strings after [many] (a nested list's items one each), else its text."""
    if reply.size() == 0 or not (reply.get(0).isVocab32() and reply.get(0).toString() == "many"):
        return [reply.toString()]
    out = []
    for i in range(1, reply.size()):
        v = reply.get(i)
        items = [v.asList().get(k) for k in range(v.asList().size())] if v.isList() else [v]
        out.extend(x.asString() if x.isString() else x.toString() for x in items)
    return out


def fail(msg):
    print("ask_status: " + msg, file=sys.stderr, flush=True)
    return 1


def ask(client, args):
    """Sends each command and prints its reply; the exit status."""
    for word in args.commands:
        cmd, reply = yarp.Bottle(), yarp.Bottle()
        cmd.addString(word)
        if not client.write(cmd, reply) or reply.size() == 0:
            return fail("no reply to `%s` from %s within %g s" % (word, args.remote, args.timeout))
        if len(args.commands) > 1:
            print("> " + word)
        for text in reply_lines(reply):
            print(text)
        sys.stdout.flush()
    return 0


def main(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("commands", nargs="*", metavar="COMMAND",
                   help="what to ask, in order: %s (default: status)" % ", ".join(COMMANDS))
    p.add_argument("--name", default="/ask_status/%d/rpc" % os.getpid(), help="the local port (default: /ask_status/PID/rpc)")
    p.add_argument("--remote", default="/careful/rpc", help="the service's rpc port (default: %(default)s)")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S", help="seconds to wait for each reply (default: %(default)s)")
    args = p.parse_args(argv)
    args.commands = args.commands or ["status"]
    # Checked here: argparse's `choices` refuses an empty `nargs="*"` list (Python 3.11).
    for word in args.commands:
        if word not in COMMANDS:
            p.error("%r is not one of %s (this example only reads)" % (word, ", ".join(COMMANDS)))
    yarp.Network.init()
    try:
        if not yarp.Network.checkNetwork(5.0):
            return fail("no YARP name server answers (conf file %s): start yarpserver or `careful yarp server`, "
                        "or set the conf with `yarp conf IP PORT`" % yarp.Network.getConfigFile())
        client = yarp.RpcClient()
        if not client.open(args.name):
            return fail("cannot open the port %s (is the name taken? --name picks another)" % args.name)
        try:
            client.asPort().setTimeout(args.timeout)
            if not yarp.Network.connect(args.name, args.remote):
                return fail("cannot connect %s to %s: is careful serve running? (`yarp name list` shows the "
                            "ports the name server knows; --remote names another)" % (args.name, args.remote))
            return ask(client, args)
        finally:
            client.close()
    except KeyboardInterrupt:
        return 0
    finally:
        yarp.Network.fini()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
