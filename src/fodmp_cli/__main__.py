from fodmp_cli.cli import console

console()
