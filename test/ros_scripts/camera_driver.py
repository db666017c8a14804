"""The camera driver of the cross-process tests: ``maptr_ros.bench.camera_driver`` (one driver
for the tests and the soak benchmark; its docstring lists the commands)."""

from maptr_ros.bench.camera_driver import main

if __name__ == "__main__":
    main()
