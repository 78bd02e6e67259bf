from contactprep.cli import run

run()
