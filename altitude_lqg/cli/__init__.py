"""The commands (`altitude-lqg <command>` / `ros2 run altitude_lqg <command>`) and the report."""

from altitude_lqg.cli.commands import COMMANDS as COMMANDS
from altitude_lqg.cli.commands import main as main
from altitude_lqg.cli.commands import usage as usage
