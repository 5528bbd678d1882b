from deploy.start import main

main()
