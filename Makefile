# The two commands of the README: `make demo` and `make test`.
# Both install missing Debian packages, then build in build/ws (a catkin
# workspace whose src/rcvc_depth is a folder of links to this one's entries).
.PHONY: all deps build test demo clean

all: build

deps:
	bash scripts/install_deps.sh

build: deps
	bash scripts/build.sh

test: build
	bash scripts/run_tests.sh

demo: build
	bash scripts/demo.sh

clean:
	rm -rf build
