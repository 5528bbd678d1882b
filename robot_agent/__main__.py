from robot_agent.cli import main

main()
