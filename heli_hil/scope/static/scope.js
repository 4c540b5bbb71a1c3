// heli-hil scope page: one EventSource to this server, uPlot charts redrawn once a frame.
// Everything it loads comes from the server that served it (see the page's CSP); the x axis is
// each sample's own time t, so in lockstep the page follows simulated time.
// window.heliScope exposes what is drawn (for the browser test and for anyone curious).
(function () {
  'use strict';
  var token = document.querySelector('meta[name="heli-scope-token"]').content;
  var tq = token ? '?token=' + encodeURIComponent(token) : '';
  var RAD = 180 / Math.PI;
  var KEEP_S = 62;            // the longest window (60 s) and a little
  var SHOW_LAST = 16;         // drawn samples exposed to the test

  var state = window.heliScope = {
    connected: false, phase: 'connecting', rows: 0, frames: 0, fps: 0, fpsHistory: [],
    window: 30, lastDrawn: null, drawnSamples: [], status: null, hello: null, final: null,
    stop: null, errors: []
  };

  var CHARTS = [
    {title: 'elevation (deg)', series: [['elevation ref', 'ref_elevation', RAD, '#90a4ae', [6, 3]],
                                        ['elevation', 'elevation', RAD, '#1565c0']]},
    {title: 'pitch (deg)', series: [['pitch ref', 'ref_pitch', RAD, '#90a4ae', [6, 3]],
                                    ['pitch', 'pitch', RAD, '#2e7d32']]},
    {title: 'travel (deg)', series: [['travel ref', 'ref_travel', RAD, '#90a4ae', [6, 3]],
                                     ['travel', 'travel', RAD, '#6d4c41']]},
    {title: 'voltages (V)', series: [['front', 'v_front', 1, '#e65100'], ['back', 'v_back', 1, '#6a1b9a']]},
    {title: 'lateness (us)', series: [['lateness', 'lateness_us', 1, '#c62828']]}
  ];

  var X = [];                 // sample time, s
  var cols = {};              // field -> display values
  var fieldIdx = null;        // field -> index in a row
  var recent = [];            // the newest raw rows (objects), for heliScope.drawnSamples
  var charts = [];
  var dirty = false;
  var es = null;

  function $(id) { return document.getElementById(id); }

  function width() { return Math.max(320, document.documentElement.clientWidth - 24); }
  // five charts in the window: its height less the header, and each chart's title and legend
  function height() { return Math.max(90, Math.floor((window.innerHeight - 130) / CHARTS.length) - 44); }

  function makeCharts() {
    var host = $('charts');
    CHARTS.forEach(function (c) {
      var div = document.createElement('div');
      div.className = 'chart';
      var h = document.createElement('h3');
      h.textContent = c.title;
      div.appendChild(h);
      host.appendChild(div);
      var data = [X];
      var series = [{label: 't (s)', value: function (u, v) { return v == null ? '-' : v.toFixed(3); }}];
      c.series.forEach(function (s) {
        if (!cols[s[1]]) cols[s[1]] = [];
        data.push(cols[s[1]]);
        series.push({label: s[0], stroke: s[3], width: 1.5, dash: s[4], points: {show: false},
                     value: function (u, v) { return v == null ? '-' : v.toFixed(2); }});
      });
      var u = new uPlot({
        width: width(), height: height(),
        scales: {x: {time: false, auto: false}},
        series: series,
        axes: [{}, {size: 56}],
        cursor: {sync: {key: 'heli'}},
        legend: {show: true}
      }, data, div);
      charts.push({u: u, data: data, div: div});
    });
    window.addEventListener('resize', function () {
      charts.forEach(function (c) { c.u.setSize({width: width(), height: height()}); });
    });
  }

  function trim() {
    var n = X.length;
    if (!n || X[0] >= X[n - 1] - KEEP_S) return;
    var lo = 0, hi = n - 1, edge = X[n - 1] - (KEEP_S - 1);
    while (lo < hi) { var mid = (lo + hi) >> 1; if (X[mid] < edge) lo = mid + 1; else hi = mid; }
    if (lo < 512 && n < 40000) return;          // cut in batches, not every frame
    X.splice(0, lo);
    Object.keys(cols).forEach(function (k) { cols[k].splice(0, lo); });
  }

  function onRows(msg) {
    var rows = msg.rows;
    var scale = {};
    CHARTS.forEach(function (c) { c.series.forEach(function (s) { scale[s[1]] = s[2]; }); });
    var ti = fieldIdx.t;
    for (var i = 0; i < rows.length; i++) {
      var r = rows[i];
      var t = r[ti];
      if (X.length && t < X[X.length - 1]) continue;   // never out of order
      X.push(t);
      for (var k in cols) {
        var v = r[fieldIdx[k]];
        cols[k].push(v == null ? null : v * scale[k]);
      }
    }
    var start = Math.max(0, rows.length - SHOW_LAST);
    for (var j = start; j < rows.length; j++) {
      var o = {};
      state.hello.fields.forEach(function (f, n) { o[f] = rows[j][n]; });
      recent.push(o);
    }
    if (recent.length > SHOW_LAST) recent.splice(0, recent.length - SHOW_LAST);
    state.rows += rows.length;
    dirty = true;
  }

  var drawTimes = [];
  function frame(ts) {
    requestAnimationFrame(frame);
    if (!dirty || !X.length) return;
    dirty = false;
    trim();
    var tmax = X[X.length - 1];
    var tmin = tmax - state.window;
    if (X[0] > tmin) { tmin = X[0]; tmax = X[0] + state.window; }   // filling the first window
    charts.forEach(function (c) {
      c.u.batch(function () {
        c.u.setData(c.data, false);
        c.u.setScale('x', {min: tmin, max: tmax});
      });
    });
    state.frames += 1;
    state.lastDrawn = recent.length ? recent[recent.length - 1] : null;
    state.drawnSamples = recent.slice();
    drawTimes.push(ts);
    while (drawTimes.length && drawTimes[0] < ts - 1000) drawTimes.shift();
    state.fps = drawTimes.length;
    $('time').textContent = 't = ' + X[X.length - 1].toFixed(2) + ' s (sample time)';
  }

  setInterval(function () {
    if (state.phase === 'flight' && state.rows > 0) state.fpsHistory.push(state.fps);
    $('s-fps').textContent = String(state.fps);
  }, 1000);

  function setBadge(text, cls) {
    var b = $('phase');
    b.textContent = text;
    b.className = 'badge ' + (cls || '');
  }

  function fmt(v, d) { return v == null ? '-' : (d == null ? String(Math.round(v)) : v.toFixed(d)); }

  function onStatus(st) {
    state.status = st;
    state.phase = st.phase;
    var lp = st.loop || {};
    $('s-clock').textContent = st.clock || '-';
    $('s-rate').textContent = fmt(st.rate_hz) + ' Hz';
    $('s-ticks').textContent = fmt(lp.ticks);
    $('s-missed').textContent = fmt(lp.missed_ticks);
    $('s-overruns').textContent = fmt(lp.overruns);
    $('s-late').textContent = st.lateness_p99_us_last_s == null ? '-' : fmt(st.lateness_p99_us_last_s, 0) + ' us';
    $('s-rx').textContent = fmt(lp.frames_rx);
    $('s-rejected').textContent = fmt(lp.frames_rejected);
    $('s-encmiss').textContent = fmt(lp.encoder_missed);
    $('s-txerr').textContent = fmt(lp.tx_errors);
    $('s-flags').textContent = (st.rig_flags && st.rig_flags.length) ? st.rig_flags.join(', ') : 'not armed';
    $('s-lost').textContent = fmt(st.lost);
    if (st.phase === 'ended' && st.final) {
      state.final = st.final;
      var reason = st.final.exit_reason || 'ended';
      setBadge(reason, reason.indexOf('fault') === 0 ? 'fault' : 'ended');
      var f = st.final.faults || [];
      $('faults').textContent = f.map(function (x) {
        return 'fault at t = ' + Number(x.t).toFixed(3) + ' s (' + x.phase + '): ' + x.kind + ': ' + x.detail;
      }).join('\n');
      $('stop').disabled = true;
      if (es) { es.close(); es = null; }
      dirty = true;
    } else if (st.phase === 'flight') {
      setBadge(st.stopping ? 'stopping' : 'flying', 'flight');
    } else {
      setBadge(st.phase, st.phase);
    }
  }

  function connect() {
    es = new EventSource('stream' + tq);
    es.addEventListener('hello', function (ev) {
      var h = JSON.parse(ev.data);
      state.hello = h;
      fieldIdx = {};
      h.fields.forEach(function (f, i) { fieldIdx[f] = i; });
      var w = Math.round(h.window_s);
      var sel = $('window');
      if (!Array.prototype.some.call(sel.options, function (o) { return Number(o.value) === w; })) {
        var opt = document.createElement('option');
        opt.value = String(w); opt.textContent = w + ' s';
        sel.appendChild(opt);
      }
      sel.value = String(w);
      state.window = w;
      state.connected = true;
    });
    es.addEventListener('rows', function (ev) { if (fieldIdx) onRows(JSON.parse(ev.data)); });
    es.addEventListener('status', function (ev) { onStatus(JSON.parse(ev.data)); });
    es.onerror = function () {
      state.connected = false;
      if (!state.final) setBadge('disconnected', 'disconnected');
    };
  }

  $('window').addEventListener('change', function (ev) {
    state.window = Math.min(60, Math.max(10, Number(ev.target.value)));
    dirty = true;
  });

  $('stop').addEventListener('click', function () {
    var btn = $('stop');
    btn.disabled = true;
    fetch('api/stop' + tq, {method: 'POST', headers: {'X-Heli-Scope': 'stop'}, cache: 'no-store'})
      .then(function (r) { return r.json().then(function (j) { return [r.status, j]; }); })
      .then(function (res) {
        state.stop = {status: res[0], body: res[1]};
        $('stopmsg').textContent = res[1].ok ? 'safe stop requested' : ('not sent: ' + res[1].why);
        if (!res[1].ok && !state.final) btn.disabled = false;
      })
      .catch(function (e) {
        state.errors.push(String(e));
        $('stopmsg').textContent = 'stop failed: ' + e;
        btn.disabled = false;
      });
  });

  makeCharts();
  connect();
  requestAnimationFrame(frame);
})();
