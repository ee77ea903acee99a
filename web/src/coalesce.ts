/**
 * Coalesced refreshes: at most one run of an async fetch in flight, and at most one more queued
 * behind it, whatever the number of calls meanwhile (their arguments merged). A storm of events
 * that each ask for the open mission again (1000 UAVs flapping stale / lost under load) then costs
 * two fetches, not one per event; and the last call still sees a fetch that started after it.
 */
export type Coalesced<A> = ((arg: A) => Promise<void>) & {
  /** Runs started so far (for the tests and the status line). */
  readonly runs: () => number;
};

export function coalesced<A>(run: (arg: A) => Promise<void>, merge: (queued: A, next: A) => A): Coalesced<A> {
  let running = false;
  let queued: { arg: A; done: Promise<void>; resolve: () => void } | null = null;
  let runs = 0;
  const start = (arg: A): Promise<void> => {
    running = true;
    runs += 1;
    let p: Promise<void>;
    try {
      p = run(arg);
    } catch (e) {
      p = Promise.reject(e);
    }
    return p.then(finish, (e: unknown) => {
      finish();
      throw e;
    });
  };
  const finish = (): void => {
    running = false;
    const q = queued;
    if (!q) return;
    queued = null;
    start(q.arg).then(q.resolve, q.resolve); // a failed run of the queue still releases its callers
  };
  const call = (arg: A): Promise<void> => {
    if (!running) return start(arg);
    if (queued) {
      queued.arg = merge(queued.arg, arg);
      return queued.done;
    }
    let resolve: () => void = () => undefined;
    const done = new Promise<void>((r) => (resolve = r));
    queued = { arg, done, resolve };
    return done;
  };
  return Object.assign(call, { runs: () => runs });
}
