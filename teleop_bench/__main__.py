from teleop_bench.cli import main

main()
