import { defineConfig } from 'vite';

// The daemon `npm run dev` talks to (its REST API, /ws and /metrics are proxied so the
// page keeps a single origin, as when the daemon serves the built files itself).
// The proxy keeps the Host header (no changeOrigin): the daemon's WebSocket Origin
// check compares Origin with Host, and both then name the dev server.
const daemon = process.env.MOTORLAB_DAEMON || 'http://127.0.0.1:8080';

export default defineConfig({
  // Root paths: the daemon serves the page at / and the assets under /assets/.
  base: '/',
  build: {
    outDir: 'dist',
    emptyOutDir: true,
    assetsDir: 'assets',
    target: 'es2020',
    // uPlot is the only dependency; one chunk keeps the page to three requests.
    chunkSizeWarningLimit: 300,
  },
  server: {
    host: '127.0.0.1',
    port: 5173,
    strictPort: true,
    proxy: {
      '/api': { target: daemon },
      '/metrics': { target: daemon },
      '/ws': { target: daemon, ws: true },
    },
  },
  preview: {
    host: '127.0.0.1',
    port: 4173,
    proxy: {
      '/api': { target: daemon },
      '/metrics': { target: daemon },
      '/ws': { target: daemon, ws: true },
    },
  },
});
