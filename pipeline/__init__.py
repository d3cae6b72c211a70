"""knitfab runs: loading input files, the stage registry, the runner, the
command line. Imports flow one way: ``pipeline -> printprep -> knitfab``."""
