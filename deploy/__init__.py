"""Deploy the exported planner on an Allegro Hand V4 over CAN, or on a simulated hand.

Layers around one bus (docs/architecture.md):

* :mod:`deploy.protocol` – V4 frames <-> values (pure, cited to the driver);
* :mod:`deploy.transport` – owns the ``can.BusABC``, counts frames it does not understand;
* :mod:`deploy.sim_hand` – a simulated hand, a node on the same bus;
* :mod:`deploy.safety` – limits, watchdog, planner checks, safe stop, exceptions;
* :mod:`deploy.loop` – the 3 ms loop slaved to the hand's position frames;
* :mod:`deploy.run` – ``python -m deploy.run planner=PATH axis=x angle=30 cycles=5 bus=sim``.

``deploy`` loads only the exported planner file (:mod:`deploy.planner_file`) and
imports no training code.  Submodules are imported on use (torch is only needed
by the planner and the loop).
"""

__all__ = ["protocol", "transport", "kinematics", "sim_hand", "safety", "planner", "loop", "outputs", "realtime", "run", "standin_planner"]
