from contactprep.cli import main

main()
