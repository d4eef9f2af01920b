"""`python -m hangnet.cli`."""

from hangnet.cli import main

main()
