"""How a problem is solved: choosing the route (:mod:`.choose`), the smoothness it needs, the plans of every
route (fixed-step Python and compiled loops, the derivative array, CVODES, stable inversion), and C export."""
