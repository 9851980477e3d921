from dtsbench.cli import entry

entry()
