"""``python -m cavlc`` runs the command line."""

from cavlc.cli import main

main()
