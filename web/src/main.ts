/**
 * The console's shell: sign-in, the header's honest states (feed, readiness, role), the hash
 * route (`#/mission/<id>/<tab>`), the render loop and the wiring between the modules. The
 * network (feed worker, REST answers) writes the store; the render loop reads it, one heavy job
 * per animation frame (`frame`): the map, else the table, events and status four times a second,
 * else one chart (each twice a second).
 *
 * Nothing about missions or the fleet is polled: the station channel (`subscribe_station`)
 * says when a mission's lifecycle or a free UAV's link changed, the mission channel when the
 * open mission's formation did, and each such event fetches what it changed. After a
 * reconnect or a `dropped` notice the events gap is filled with `after_id`; a new
 * `session_id` (a restarted server) reloads everything (resync.ts). Only `/readyz` is polled.
 */
import "./style.css";
import { Api, ApiError, type Mission, type MissionEvent, type Prediction, predictionWords, type Role } from "./api";
import { CatchUp } from "./catchup";
import { coalesced } from "./coalesce";
import { Charts, type WindowS } from "./charts";
import { el, guard, setText } from "./dom";
import type { WorkerIn, WorkerOut } from "./feed/frames";
import { ColumnMemo } from "./feed/memo";
import type { FeedStatus } from "./feed/ws";
import { FrameJobs } from "./framejobs";
import { MapView } from "./map";
import { EventsPanel } from "./panels/events";
import { GraphPanel } from "./panels/graph";
import { MissionsPanel } from "./panels/missions";
import { PolarPlot } from "./panels/polar";
import type { Plan } from "./replay";
import { ReplayBar } from "./replaybar";
import { afterDropped, SessionWatch } from "./resync";
import { clearToken, loadToken, NEEDS, refusal, saveToken, whoami } from "./session";
import { SpecForm } from "./specform";
import { Store } from "./store";
import { FleetTable } from "./table";

const $ = <T extends HTMLElement>(id: string): T => document.getElementById(id) as T;
const TABS = ["fleet", "events", "graph", "missions"] as const;
type Tab = (typeof TABS)[number];

let token: string | null = loadToken(sessionStorage);
let role: Role | null = null;
let who = "";
const sessionWatch = new SessionWatch();
const api = new Api(() => token);
const store = new Store();
let mission: Mission | null = null;
let missionId: string | null = null;
let tab: Tab = "fleet";
let ready: { ready: boolean; why: string } = { ready: false, why: "not checked yet" };
let worker: Worker | null = null;

// ---- confirmation dialog -------------------------------------------------------------------
const dialog = $<HTMLDialogElement>("confirm");
function confirmDialog(title: string, lines: (string | Node)[]): Promise<boolean> {
  setText($("confirm-title"), title);
  $("confirm-body").replaceChildren(...lines.filter(Boolean).map((l) => (typeof l === "string" ? el("p", { text: l }) : l)));
  dialog.returnValue = ""; // Escape keeps the previous value: never let it confirm
  dialog.showModal();
  return new Promise((resolve) => {
    dialog.addEventListener("close", () => resolve(dialog.returnValue === "ok"), { once: true });
  });
}

// ---- modules ---------------------------------------------------------------------------------
const map = new MapView($<HTMLCanvasElement>("map"), store, $("readout"));
const table = new FleetTable(store, api, confirmDialog);
const events = new EventsPanel(store);
const graph = new GraphPanel();
const missions = new MissionsPanel(api, confirmDialog);
const replay = new ReplayBar(store, api, replayPlan);
document.querySelector(".mapwrap")!.before(replay.root);
replay.onSeek = () => charts.update(store, mission?.spec ?? null, [...table.selected], true);
replay.onExit = () => {
  const id = missionId;
  missionId = null;
  if (id) void openMission(id); // live again, from the store's present
};
$("replay").addEventListener("click", () => {
  if (missionId && !replay.active) void replay.enter(missionId);
});

/** What a replay needs of the open mission's plan: architecture, circle, θ_d, slots, target track. */
function replayPlan(): Plan | null {
  if (!mission) return null;
  const sp = mission.spec as { standoff_radius_m?: number; target?: { position_m?: number[]; velocity_mps?: number[] }; uavs?: unknown[] };
  const p = sp.target?.position_m ?? [0, 0];
  const v = sp.target?.velocity_mps ?? [0, 0];
  const n = mission.uavs.filter((u) => u.active).length || (sp.uavs?.length ?? 0);
  const theta = mission.uavs[0]?.spacing_deg;
  return { architecture: mission.architecture, radius_m: Number(sp.standoff_radius_m) || 0, spacing_rad: ((theta ?? 360 / Math.max(1, n)) * Math.PI) / 180, target: { x: p[0], y: p[1], vx: v[0], vy: v[1] } };
}
const catchUp = new CatchUp(api, store, () => missionId, (free) => missions.showFree(free));
const form = new SpecForm(api);
const charts = new Charts([...document.querySelectorAll<HTMLElement>(".chart")], $("chart-key"));
$("panel-fleet").append(table.root);
$("panel-events").append(events.root);
const polar = new PolarPlot();
$("panel-graph").append(polar.root, graph.root);
$("panel-missions").append(missions.root, el("h3", { text: "New mission" }), form.root);
const focusUav = (id: string) => {
  if (!map.centreOn(id)) setText($("readout"), `${id} has no position yet`);
};
table.onFocusUav = focusUav;
events.onFocusUav = focusUav;
table.onSelect = (ids) => {
  map.selected = new Set(ids);
  charts.update(store, mission?.spec ?? null, [...ids], true);
};
missions.onOpen = (id) => navigate(id, "fleet");
missions.onChanged = () => void refreshMissions();
form.onCreated = (id) => {
  void refreshMissions();
  navigate(id, "missions");
};

// ---- sign-in and role ----------------------------------------------------------------------
function applyRole(): void {
  const write = refusal(role, NEEDS.missionWrite);
  table.setCommandReason(refusal(role, NEEDS.uavCommand));
  missions.setWriteReason(write);
  form.setWriteReason(write);
  setText($("role"), role ? `signed in as ${role}` : "not signed in");
  $("role").title = role ? `token ${who}` : "";
  $("signin").hidden = role !== null;
  $("signout").hidden = role === null;
  if (role) {
    form.schedule();
    void form.loadPresets();
  }
}

async function signIn(candidate: string): Promise<void> {
  const msg = $("signin-msg");
  setText(msg, "checking the token…");
  const previous = token;
  token = candidate;
  try {
    const w = await whoami(api);
    role = w.role;
    who = w.name;
  } catch (e) {
    token = previous;
    role = null;
    clearToken(sessionStorage);
    setText(msg, `Sign-in refused: ${e instanceof ApiError ? e.detail : String(e)}`);
    applyRole();
    return;
  }
  saveToken(sessionStorage, candidate);
  setText(msg, "");
  ($("token") as HTMLInputElement).value = "";
  applyRole();
  connectFeed();
  route(); // a mission named in the hash wins over the automatic pick
  await Promise.all([refreshMissions(), catchUp.refreshFree()]);
}

function signOut(): void {
  token = null;
  role = null;
  clearToken(sessionStorage);
  post({ cmd: "close" });
  mission = null;
  missionId = null;
  store.reset();
  applyRole();
  renderMission();
}

$("signin").addEventListener("submit", (e) => {
  e.preventDefault();
  const v = ($("token") as HTMLInputElement).value.trim();
  if (v) void signIn(v);
  else setText($("signin-msg"), "enter an access token");
});
$("signout").addEventListener("click", signOut);

// ---- live feed (Web Worker) ------------------------------------------------------------------
function post(m: WorkerIn): void {
  worker?.postMessage(m);
}

function connectFeed(): void {
  if (!worker) {
    worker = new Worker(new URL("./feed/worker.ts", import.meta.url), { type: "module" });
    worker.onmessage = (ev: MessageEvent<WorkerOut>) => onFeed(ev.data);
  }
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  // The token goes as a subprotocol (or buys a one-use ticket): never in a URL (worker.ts).
  post({ cmd: "station", on: true });
  post({ cmd: "connect", url: `${proto}//${location.host}/api/v1/ws`, token: token ?? "" });
  if (missionId) post({ cmd: "subscribe", mission_id: missionId, max_rate_hz: 10 });
}

/** The feed is live again: what to fetch depends on whether the server is the same one (resync.ts). */
function onLive(sessionId: string, serverTimeNs: number): void {
  const how = sessionWatch.live(sessionId, serverTimeNs, Date.now());
  if (how === "first") return; // signIn and openMission fetch everything
  void refreshMissions();
  void catchUp.refreshFree();
  if (!missionId) return;
  if (how === "restart") {
    void refreshMission(true);
    void catchUp.loadEvents(missionId);
  } else void catchUp.fillEvents(missionId);
}

function onStationEvent(e: MissionEvent): void {
  if (e.type.startsWith("mission.")) {
    void refreshMissions();
    if (e.mission_id === missionId) void refreshMission(true);
    if (/^mission\.(started|completed|aborted|recovered|replanned)/.test(e.type)) void catchUp.refreshFree();
    return;
  }
  catchUp.onFreeUavEvent(e);
}

const memo = new ColumnMemo(); // every state frame goes through it, shown or not (memo.ts)

function onFeed(m: WorkerOut): void {
  if (m.kind === "state") memo.expand(m.mission_id, m.cols);
  if (m.kind === "status") {
    store.feed = m.status;
    if (m.status.state === "live") onLive(m.status.session_id, m.status.server_time_ns);
  } else if (m.kind === "dropped") {
    store.framesDropped += m.count;
    const act = afterDropped(m, missionId);
    if (act.fillEvents && missionId) void catchUp.fillEvents(missionId);
    if (act.reloadStation) {
      void refreshMissions();
      void catchUp.refreshFree();
    }
  } else if (m.kind === "station_event") onStationEvent(m.event as unknown as MissionEvent);
  else if (m.kind === "info") {
    if (m.op === "error") feedError = JSON.parse(m.detail).detail ?? m.detail;
  } else if (m.mission_id !== missionId || replay.active) return; // a replay shows stored data only
  else if (m.kind === "state") store.applyState(m.cols);
  else if (m.kind === "metrics") store.applyMetrics(m.metrics);
  else if (m.kind === "event") {
    const e = m.event as unknown as MissionEvent;
    store.applyEvent(e);
    if (/^mission\.(replanned|started|aborted|completed|recovered)|^uav\.(joined|removed|lost)/.test(e.type)) void refreshMission(true);
  }
}
let feedError = "";

function feedWords(f: FeedStatus, nowMs: number): [string, string] {
  switch (f.state) {
    case "connecting":
      return ["connecting…", "warn"];
    case "live": {
      const idle = Number.isFinite(store.lastFrameMs) ? (nowMs - store.lastFrameMs) / 1000 : Infinity;
      if (mission?.state === "running" && idle > 2) return [`live — no data for ${Number.isFinite(idle) ? idle.toFixed(0) : "∞"} s`, "warn"];
      return ["live", "good"];
    }
    case "reconnecting":
      return [`reconnecting (attempt ${f.attempt}): ${f.reason}`, "bad"];
    case "closed":
      return [`closed: ${f.reason}`, "bad"];
  }
}

// ---- missions and routing ------------------------------------------------------------------
let allMissions: Mission[] = [];
async function refreshMissions(): Promise<void> {
  if (!role) return;
  try {
    allMissions = (await api.missions()).missions;
  } catch (e) {
    setText($("signin-msg"), e instanceof ApiError ? e.detail : String(e));
    return;
  }
  if (!missionId && allMissions.length) {
    const pick = [...allMissions].reverse().find((m) => m.state === "running") ?? allMissions[allMissions.length - 1];
    navigate(pick.id, tab, true);
  }
  renderMission();
}

/** The open mission (and its graph when `withGraph`) fetched again; coalesced (coalesce.ts): an
 * event storm costs two fetches of the 1000-UAV mission, not one per event. */
const refreshMission = coalesced(fetchMission, (a: boolean, b: boolean) => a || b);

async function fetchMission(withGraph: boolean): Promise<void> {
  if (!missionId || !role) return;
  const id = missionId;
  try {
    const m = await api.mission(id);
    if (id !== missionId) return;
    mission = m;
    map.radius_m = Number(m.spec.standoff_radius_m) || 0;
    const tp = (m.spec.target as { position_m?: [number, number] } | undefined)?.position_m;
    map.plannedTarget = tp ? { x: tp[0], y: tp[1] } : null;
    map.emptyText = m.state === "draft" ? `mission ${m.id} is a draft: no UAV flies it yet (start it in Missions)` : `waiting for the first state of mission ${m.id}`;
    if (predicted.key !== `${m.id}:${m.uavs.length}`) void predict(m);
    if (withGraph || map.edges.length === 0) {
      const g = await api.graph(id);
      map.edges = g.edges;
      graph.show(g);
    }
  } catch (e) {
    if (e instanceof ApiError && e.status === 404) {
      mission = null;
      graph.show(null, `mission ${id} does not exist (deleted?)`);
    }
  }
  renderMission();
}

/** The open mission's predicted convergence (POST /feasibility of the spec it flies), once per formation. */
let predicted: { key: string; p: Prediction | null } = { key: "", p: null };
async function predict(m: Mission): Promise<void> {
  predicted = { key: `${m.id}:${m.uavs.length}`, p: null };
  try {
    predicted.p = (await api.feasibility(m.spec)).predicted_convergence ?? null;
  } catch {
    /* shown as unknown */
  }
}

function convergenceWords(): string {
  const m = store.metrics;
  const at = typeof m?.converged_at_s === "number" ? `measured: converged at t = ${m.converged_at_s.toFixed(0)} s` : "measured: not converged yet";
  return predicted.p ? `${predictionWords(predicted.p)}; ${at}` : "";
}

async function openMission(id: string): Promise<void> {
  if (replay.active && id !== missionId) replay.exit();
  if (missionId && missionId !== id) post({ cmd: "unsubscribe", mission_id: missionId });
  missionId = id;
  mission = null;
  map.edges = [];
  store.reset();
  post({ cmd: "subscribe", mission_id: id, max_rate_hz: 10 });
  await refreshMission(true);
  await catchUp.loadEvents(id);
}

function renderMission(): void {
  missions.show(allMissions, mission);
  setText($("mission-title"), mission ? `${mission.name} · ${mission.id} · ${mission.state} · ${mission.architecture}` : "no mission open");
}

function navigate(id: string | null, t: Tab, replace = false): void {
  const h = id ? `#/mission/${id}/${t}` : `#/${t}`;
  if (replace) history.replaceState(null, "", h);
  else location.hash = h;
  route();
}

function route(): void {
  const m = /^#\/(?:mission\/([a-z0-9-]+)\/)?(\w+)?/.exec(location.hash);
  const id = m?.[1] ?? missionId;
  tab = (TABS as readonly string[]).includes(m?.[2] ?? "") ? (m![2] as Tab) : tab;
  for (const t of TABS) {
    const b = $(`tab-${t}`);
    b.setAttribute("aria-selected", String(t === tab));
    b.tabIndex = t === tab ? 0 : -1;
    $(`panel-${t}`).hidden = t !== tab;
  }
  if (tab === "fleet") table.refresh(mission, true);
  if (tab === "events") events.render(true);
  if (role && id && id !== missionId) void openMission(id);
}
window.addEventListener("hashchange", route);
for (const t of TABS) $(`tab-${t}`).addEventListener("click", () => navigate(missionId, t));
$("tabs").addEventListener("keydown", (e) => {
  const i = TABS.indexOf(tab);
  const d = e.key === "ArrowRight" ? 1 : e.key === "ArrowLeft" ? -1 : 0;
  if (!d) return;
  const next = TABS[(i + d + TABS.length) % TABS.length];
  navigate(missionId, next);
  $(`tab-${next}`).focus();
});

// ---- map toolbar, chart window ---------------------------------------------------------------
$("fit").addEventListener("click", () => map.fit());
$("zoom-in").addEventListener("click", () => map.zoom(1.25));
$("zoom-out").addEventListener("click", () => map.zoom(0.8));
const follow = $<HTMLInputElement>("follow");
follow.addEventListener("change", () => (map.follow = follow.checked));
$<HTMLSelectElement>("window").addEventListener("change", (e) => {
  const v = (e.target as HTMLSelectElement).value;
  charts.win = (v === "all" ? "all" : Number(v)) as WindowS;
  charts.update(store, mission?.spec ?? null, [...table.selected], true);
});

// ---- polls and the render loop -------------------------------------------------------------
async function pollReady(): Promise<void> {
  try {
    const r = await api.readiness();
    // /readyz checks are words per part: "ok", or what is wrong with it (server/station.py).
    const bad = Object.entries(r.checks).filter(([, v]) => v !== "ok");
    ready = { ready: r.ready, why: r.ready ? "" : bad.map(([k, v]) => `${k} ${String(v)}`).join(", ") || "starting" };
  } catch (e) {
    ready = { ready: false, why: e instanceof ApiError ? e.detail : String(e) };
  }
}
setInterval(() => void pollReady(), 3000);
void pollReady();

const jobs = new FrameJobs(charts.count);

/** The panels, header pills and status words (four times a second). */
function slowWork(now: number): void {
  // A hidden panel is brought up to date every 2 s only (route() redraws it when shown).
  const hiddenToo = jobs.hiddenDue(now);
  if (tab === "fleet" || hiddenToo) table.refresh(mission);
  if (tab === "events" || hiddenToo) events.render();
  if (tab === "graph" && mission) polar.draw(store, mission.architecture, ((mission.uavs[0]?.spacing_deg ?? 90) * Math.PI) / 180);
  const [words, cls] = role ? feedWords(store.feed, now) : ["not signed in", "warn"];
  const feed = $("feed");
  setText(feed, `feed: ${words}`);
  feed.title = feed.textContent ?? "";
  feed.className = `pill ${cls}`;
  const rd = $("ready");
  setText(rd, ready.ready ? "server ready" : `server not ready: ${ready.why}`);
  rd.title = rd.textContent ?? "";
  rd.className = `pill ${ready.ready ? "good" : "bad"}`;
  const dr = $("dropped");
  dr.hidden = store.framesDropped === 0;
  setText(dr, `frames dropped: ${store.framesDropped}`);
  setText($("feed-error"), feedError ? `server said: ${feedError}` : "");
  const ses = $("session");
  setText(ses, sessionWatch.words());
  ses.className = `pill ${sessionWatch.restarts ? "warn" : "muted"}`;
  ses.title = sessionWatch.sessionId ? `server session id ${sessionWatch.sessionId}${store.gapsFilled ? `; ${store.gapsFilled} events gap-filled` : ""}` : "";
  setText($("tline"), Number.isFinite(store.lastT) ? `t = ${store.lastT.toFixed(1)} s` : "t = –");
  setText($("convergence"), convergenceWords());
}

/**
 * One animation frame: the map's redraw (a state frame or the view changed), and at most one other
 * heavy job (FrameJobs), so a state frame's work is spread over the next frames instead of one long
 * frame (issue 14: p95 frame time).
 */
function frame(now: number): void {
  replay.tick(now);
  const drew = map.draw(now);
  follow.checked = map.follow;
  const job = jobs.next(now, drew);
  if (job === "panels") slowWork(now);
  else if (job === "chart") charts.updateOne(jobs.takeChart(), store, mission?.spec ?? null, [...table.selected]);
  requestAnimationFrame(frame);
}
requestAnimationFrame(frame);

// Read-only counters for tools (bench/dashboard.py): state frames handled, frames the server dropped,
// UAVs and events held.
(window as unknown as { skyringStats: () => Record<string, number> }).skyringStats = () => ({
  stateFrames: store.stateFrames,
  framesDropped: store.framesDropped,
  uavs: store.ids.length,
  events: store.events.length,
});

applyRole();
route();
graph.show(null);
guard($<HTMLButtonElement>("signin-button"), "");
if (token) void signIn(token);
