import { defineConfig } from 'vite';

// The daemon `npm run dev` talks to (its REST API, /ws and /metrics are proxied so the
// page keeps a single origin, as when the daemon serves the built files itself).
// The daemon serves only requests that name it (Host, else 421) and takes changes
// and the stream only from its own origin (Origin, else 403): the proxy presents
// both as the daemon's, as its own page would. Development only: the dev server
// listens on 127.0.0.1.
const daemon = process.env.MOTORLAB_DAEMON || 'http://127.0.0.1:8080';
const toDaemon = { target: daemon, changeOrigin: true, headers: { origin: daemon } };

export default defineConfig({
  // Root paths: the daemon serves the page at / and the assets under /assets/.
  base: '/',
  build: {
    outDir: 'dist',
    emptyOutDir: true,
    assetsDir: 'assets',
    target: 'es2020',
    // uPlot is the dashboard's only dependency. The lab view (lab.html, `motorlab
    // lab`) is a page of its own with the NATS client; the two share a small chunk
    // of DOM helpers.
    chunkSizeWarningLimit: 300,
    rollupOptions: {
      input: { index: 'index.html', lab: 'lab.html' },
    },
  },
  server: {
    host: '127.0.0.1',
    port: 5173,
    strictPort: true,
    proxy: {
      '/api': toDaemon,
      '/metrics': toDaemon,
      '/ws': { ...toDaemon, ws: true },
    },
  },
  preview: {
    host: '127.0.0.1',
    port: 4173,
    proxy: {
      '/api': toDaemon,
      '/metrics': toDaemon,
      '/ws': { ...toDaemon, ws: true },
    },
  },
});
