"""``python -m clapmpc.cli``: the same as the ``clapmpc`` command."""

from clapmpc.cli import main

main()
