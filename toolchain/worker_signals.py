"""Imported first by the fork server that starts `parallel.ordered_map`'s workers: no Ctrl-C there.

Ctrl-C at a terminal goes to the whole process group. The parent alone answers it (one
"interrupted" line, then it ends the pool); a worker or the fork server that took it too would
print its own KeyboardInterrupt traceback after that line. The fork server imports this module
before it saves the signal handlers that every worker it forks restores, so from here on no
worker ever starts with Ctrl-C armed, not even for the moment before the pool's initializer.
Never imported by the parent process itself.
"""

import signal

signal.signal(signal.SIGINT, signal.SIG_IGN)
