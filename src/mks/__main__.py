from mks.cli import entry

entry()
