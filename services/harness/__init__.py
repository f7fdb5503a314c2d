"""What tests, benchmarks, recording and training share to drive the stack: the LocalBus
stack and its recorder (:mod:`.stack`), process fleets spawned from compose
(:mod:`.processes`) and the headless chromium (:mod:`.browser`). One of each."""
