import os
import sys
import traceback

from .cli import main

# The work is done (or failed): end the process here, whatever ended it. Blender 4.5's bpy
# module can deadlock in its exit handlers once the add-on is registered (a destructor waits
# on a condition its delayed-close thread waits on), which would keep a farm task running until
# its time limit; an unexpected exception is printed first and exits 1.
status = 1
try:
    status = main()
except SystemExit as exc:                   # argparse's usage errors and --help
    status = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    if exc.code is not None and not isinstance(exc.code, int):
        print(exc.code, file=sys.stderr)
except BaseException:                       # noqa: BLE001 - reported, then the exit below
    traceback.print_exc()
finally:
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)
