"""What tests, benchmarks, recording and training share to drive the stack, one of each:

- :mod:`.stack`: the fleet's nodes on one LocalBus (:class:`~.stack.Stack`), the recorder
  (:class:`~.stack.Tape`) and the truth relay that stands in for localizer and perception;
- :mod:`.trial`: one seeded S8.3 scenario with the decision stack in the loop;
- :mod:`.processes`: services of the compose file as real processes
  (:class:`~.processes.ProcessFleet`);
- :mod:`.swap_watch`: a hot swap as the consumers see it (observer and replay);
- :mod:`.synthetic`: candidates in the planner's shapes without a planner;
- :mod:`.browser`: the headless Debian chromium, driven by playwright.
"""
