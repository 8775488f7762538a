"""The shared vocabulary every package of teapluck speaks.

Events, the finger's commands, vision targets, clocks, the event-source
interface, log topics, message dataclasses and their schemas, fault names,
exit codes and the common error types. It sits on the bottom floor: it
imports nothing else of teapluck, so drivers, vision, the runtime, the replay
tools and the applications can all build on it (``docs/architecture.md``).
"""
