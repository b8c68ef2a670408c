import os
import sys

from .verdict import main

code = main()
# kernel: exit without tearing down the parsed certificate (0.25 s for chesi_4d's 93,513 cover
# nodes): the checker writes no file, the verdict is printed and flushed, a cluster is closed
sys.stdout.flush()
sys.stderr.flush()
os._exit(code)
