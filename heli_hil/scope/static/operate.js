// heli-hil scope page: the operate panel, when the flight was started with --operate.
// Every change goes through this server to the flight's control channel (/api/operate), which checks
// it exactly as it checks heli-hil ctl's; the panel only shows what the channel answered.
// window.heliOperate exposes the channel's status and the last answer (for the browser test).
(function () {
  'use strict';
  var token = document.querySelector('meta[name="heli-scope-token"]').content;
  var tq = token ? '?token=' + encodeURIComponent(token) : '';
  var DEG = Math.PI / 180;
  var RETRY_MS = 1000;   // until the flight's control channel answers
  var AXES = ['elevation', 'pitch', 'travel'];
  var op = window.heliOperate = {enabled: false, status: null, last: null, errors: [], shownGains: null};

  function $(id) { return document.getElementById(id); }

  function show(a) {
    op.last = a;
    var el = $('op-outcome');
    el.className = a.ok ? 'applied' : 'refused';
    var when = a.tick != null ? ' at tick ' + a.tick + ' (t ' + Number(a.t).toFixed(3) + ' s)' : '';
    el.textContent = (a.ok ? 'applied' : 'refused') + when + ': ' + (a.detail || '');
  }

  function post(req) {
    return fetch('api/operate' + tq, {method: 'POST', cache: 'no-store', body: JSON.stringify(req),
                                      headers: {'X-Heli-Scope': 'operate', 'Content-Type': 'application/json'}})
      .then(function (r) { return r.json(); })
      .then(function (a) { show(a); return refresh(); })
      .catch(function (e) { op.errors.push(String(e)); show({ok: false, detail: 'not sent: ' + e}); });
  }

  function fillGains(params) {
    var host = $('op-gains');
    host.textContent = '';
    Object.keys(params).forEach(function (k) {
      var p = params[k];
      if (p.kind !== 'float' && p.kind !== 'int') return;   // numbers here; lists and choices by heli-hil ctl
      var range = '[' + (p.min == null ? '-inf' : p.min) + ', ' + (p.max == null ? 'inf' : p.max) + ']';
      var lab = document.createElement('label');
      lab.className = 'op-gain';
      lab.appendChild(document.createTextNode(k + ' '));
      var inp = document.createElement('input');
      inp.type = 'number';
      inp.step = 'any';
      inp.value = String(p.value);
      inp.dataset.gain = k;
      inp.dataset.kind = p.kind;
      inp.dataset.was = String(p.value);
      lab.appendChild(inp);
      lab.appendChild(document.createTextNode(' ' + range));
      host.appendChild(lab);
    });
  }

  function refresh() {
    return fetch('api/operate' + tq, {cache: 'no-store'})
      .then(function (r) { return r.json(); })
      .then(function (st) {
        if (st.outcome === 'off') return;   // flown without --operate: the panel stays hidden
        if (st.outcome !== 'status') {      // the channel not up yet (it designs every shipped config
          if (!op.enabled) setTimeout(refresh, RETRY_MS);   // first, seconds after this page is served)
          return;
        }
        op.enabled = true;
        op.status = st;
        $('operate').hidden = false;
        $('op-controller').textContent = st.controller + ' (' + st.law + ')';
        var sel = $('op-configs');
        if (!sel.options.length) {
          st.configs.forEach(function (c) {
            var o = document.createElement('option');
            o.value = c;
            o.textContent = c;
            sel.appendChild(o);
          });
        }
        var shown = st.controller + ' ' + JSON.stringify(st.params);
        if (op.shownGains !== shown) {
          fillGains(st.params);
          op.shownGains = shown;
        }
      })
      .catch(function (e) {
        op.errors.push(String(e));
        if (!op.enabled) setTimeout(refresh, RETRY_MS);
      });
  }

  $('op-set').addEventListener('click', function () {
    var args = {};
    AXES.forEach(function (ax) {
      var v = $('op-' + ax).value;
      if (v !== '') args[ax] = Number(v) * DEG;
    });
    if (!Object.keys(args).length) { show({ok: false, detail: 'fill in a set-point (deg)'}); return; }
    post({op: 'set_reference', args: args});
  });
  $('op-resume').addEventListener('click', function () { post({op: 'resume', args: {}}); });
  $('op-switch').addEventListener('click', function () {
    post({op: 'switch', args: {config: $('op-configs').value}});
  });
  $('op-apply').addEventListener('click', function () {
    var args = {};
    Array.prototype.forEach.call(document.querySelectorAll('#op-gains input'), function (inp) {
      if (inp.value === '' || inp.value === inp.dataset.was) return;   // an emptied box is not a 0
      args[inp.dataset.gain] = inp.dataset.kind === 'int' ? parseInt(inp.value, 10) : Number(inp.value);
    });
    if (!Object.keys(args).length) { show({ok: false, detail: 'no gain changed'}); return; }
    post({op: 'set_gain', args: args});
  });

  refresh();
})();
