"""What pyproject.toml cannot say to setuptools: the shipped recipes as the package `toolchain.recipes`.

The recipes stay in the repository's `recipes/` folder (the README and the tests name
`recipes/X.yaml`); in a wheel they are `toolchain/recipes/`, beside the code that reads them
(toolchain/shipped_recipes.py). pyproject's `packages.find` cannot map a folder outside the
package, and an explicit list there would drop any subpackage added later, so the packages
are found here: every `toolchain*` folder, as pyproject's find did, plus the recipes.
"""

from setuptools import find_namespace_packages, setup

setup(
    packages=find_namespace_packages(include=["toolchain*"]) + ["toolchain.recipes"],
    package_dir={"toolchain.recipes": "recipes"},
)
