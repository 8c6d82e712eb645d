"""Component kernels of cyclerail: small pure JAX functions of arrays, SI units.

One physical component per module; every function is jit/vmap/grad-safe (no Python
branching on traced values) and its docstring cites the equation it implements
(``thesis (2.x)`` = Källkvist 2011, ``paper (n)`` = the IFAC common-rail paper).
"""
