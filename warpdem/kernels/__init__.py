"""Every Warp ``@wp.kernel`` and ``@wp.func`` of warpdem, grouped by job.

- :mod:`.contact_laws` -- contact laws (one ``@wp.func`` signature each) and the dispatcher
- :mod:`.broadphase`   -- neighbour (Verlet) list build with contact-history remap
- :mod:`.contact`      -- the single pair loop: particle-particle, particle-plane, particle-mesh
- :mod:`.integration`  -- symplectic Euler, boundary kinematics, run monitor
- :mod:`.packed`       -- 16-byte loads and stores of packed particle data and contact histories
- :mod:`.grid`         -- the cell grid behind the rebuild (a counting sort into cells)
- :mod:`.bonds`        -- bonded-particle model: bond formation, forces and breakage
- :mod:`.bodies`       -- rigid multi-sphere bodies

Python orchestration lives in :mod:`warpdem.solver`; nothing here allocates or decides.
"""
