"""One formation agent: settings (the launcher's only import), records, scheduling, the
control loop and the process lifecycle. See docs/agent.md."""
