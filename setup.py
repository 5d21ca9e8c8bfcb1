"""Map the repository root onto the `regime` package: core/ -> regime.core, and so on."""

from setuptools import find_packages, setup

setup(
    packages=["regime"]
    + [f"regime.{name}" for name in find_packages(include=["core*", "plugins*"])],
    package_data={"regime": ["py.typed"],
                  "regime.plugins.paper": ["*.yaml"]},  # the paper's numbers and claims
)
