// Build of the operator console: one page, its Web Worker, uPlot; everything bundled (no CDN).
import { defineConfig } from "vitest/config";

export default defineConfig({
  base: "/",
  build: { outDir: "dist", emptyOutDir: true, sourcemap: false, target: "es2022", chunkSizeWarningLimit: 800 },
  worker: { format: "es" },
  test: { include: ["test/**/*.test.ts"], environment: "node" },
});
