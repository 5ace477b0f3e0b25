from station.bench.cli import main

main()
